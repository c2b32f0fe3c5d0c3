//! Who may use the console: the login token, sessions with their CSRF tokens, and the limit on
//! failed logins. Pure, apart from drawing random tokens and reading the token file.
//!
//! ```text
//!  no session ──GET any page──▶ the login page (nothing else is served), which remembers the page
//!      │ POST /login with the token ──wrong──▶ 401; the 5th failure in a minute locks logins (429)
//!      ▼ right (and not locked): to the page first asked for, only ever one of the console's own
//!  session: an HttpOnly, SameSite=Strict cookie; every state-changing form carries its CSRF token
//!      │ idle for SESSION_IDLE, logged out, or pushed out by the MAX_SESSIONS+1st
//!      ▼
//!  no session
//! ```

use std::collections::{HashMap, VecDeque};
use std::io::Read as _;
use std::path::Path;
use std::time::Duration;

use tokio::time::Instant;

/// A session ends after this long without a request.
pub const SESSION_IDLE: Duration = Duration::from_secs(12 * 3600);
/// Sessions kept at once; a new one pushes out the least recently used.
pub const MAX_SESSIONS: usize = 32;
/// Failed logins within [`LOGIN_WINDOW`] that lock logins until the oldest of them leaves it.
pub const MAX_FAILED_LOGINS: usize = 5;
/// How long a failed login counts towards [`MAX_FAILED_LOGINS`].
pub const LOGIN_WINDOW: Duration = Duration::from_secs(60);

/// The cookie that carries the session id.
pub const SESSION_COOKIE: &str = "botronka_session";

/// 32 random bytes as 64 hex digits, from the kernel's generator.
pub fn random_token() -> std::io::Result<String> {
    let mut bytes = [0_u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|byte| format!("{byte:02x}")).collect())
}

/// Why the login token is not available.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    /// The token file exists but could not be read.
    #[error("cannot read the console token {path}: {source}")]
    Read {
        /// Path of the token file as `Path::display` shows it, for the message.
        path: String,
        /// Why reading failed.
        source: std::io::Error,
    },
    /// The token file was missing and could not be created (its directory, the random bytes, the write).
    #[error("cannot create the console token {path}: {source}")]
    Create {
        /// Path of the token file as `Path::display` shows it, for the message.
        path: String,
        /// Why creating it failed.
        source: std::io::Error,
    },
    /// The token file's text is not a valid token.
    #[error("the console token {path} is {problem}: expected 32 to 128 letters and digits on one line")]
    Malformed {
        /// Path of the token file as `Path::display` shows it, for the message.
        path: String,
        /// What is wrong with it, from [`parse_token`] ("empty", "of the wrong length", ...).
        problem: &'static str,
    },
}

/// The token in `path`; a missing file is created with a fresh token, readable by its owner only.
pub fn load_or_create_token(path: &Path) -> Result<String, TokenError> {
    let shown = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(text) => parse_token(&text).map_err(|problem| TokenError::Malformed { path: shown, problem }),
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
            let create = |source| TokenError::Create { path: shown.clone(), source };
            let token = random_token().map_err(create)?;
            if let Some(dir) = path.parent().filter(|dir| !dir.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(create)?;
            }
            write_private(path, &format!("{token}\n")).map_err(create)?;
            tracing::info!(path = %shown, "created the console's login token (`botronka console-token` prints it)");
            Ok(token)
        }
        Err(source) => Err(TokenError::Read { path: shown, source }),
    }
}

/// The token in a token file's text.
pub fn parse_token(text: &str) -> Result<String, &'static str> {
    let token = text.trim();
    if token.lines().count() != 1 {
        return Err(if token.is_empty() { "empty" } else { "more than one line" });
    }
    if !(32..=128).contains(&token.len()) {
        return Err("of the wrong length");
    }
    if !token.chars().all(|c| c.is_ascii_alphanumeric()) {
        return Err("not letters and digits");
    }
    Ok(token.to_owned())
}

/// Writes a new file only its owner can read (mode 0600), failing if it exists.
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let mut file = std::fs::OpenOptions::new().write(true).create_new(true).mode(0o600).open(path)?;
    file.write_all(text.as_bytes())?;
    file.sync_all()
}

/// Equal, in a time that depends only on the lengths.
pub fn same_secret(given: &str, expected: &str) -> bool {
    given.len() == expected.len() && given.bytes().zip(expected.bytes()).fold(0_u8, |diff, (a, b)| diff | (a ^ b)) == 0
}

/// A logged-in browser.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Session {
    /// The token every state-changing form of this session carries.
    pub csrf: String,
    last_used: Instant,
}

/// The open sessions by id.
#[derive(Debug, Default)]
pub struct Sessions {
    open: HashMap<String, Session>,
}

impl Sessions {
    /// Opens a session with these (random) id and CSRF token at `now`.
    pub fn open(&mut self, id: String, csrf: String, now: Instant) {
        self.expire(now);
        if self.open.len() >= MAX_SESSIONS
            && let Some(oldest) =
                self.open.iter().min_by_key(|(_, session)| session.last_used).map(|(id, _)| id.clone())
        {
            self.open.remove(&oldest);
        }
        self.open.insert(id, Session { csrf, last_used: now });
    }

    /// The session `id`, if open, marked as used at `now`.
    pub fn touch(&mut self, id: &str, now: Instant) -> Option<Session> {
        self.expire(now);
        let session = self.open.get_mut(id)?;
        session.last_used = now;
        Some(session.clone())
    }

    /// Ends the session `id` (logging out); an unknown id is ignored.
    pub fn close(&mut self, id: &str) {
        self.open.remove(id);
    }

    fn expire(&mut self, now: Instant) {
        self.open.retain(|_, session| now.saturating_duration_since(session.last_used) < SESSION_IDLE);
    }
}

/// Counts failed logins; too many lock logging in for a while, right token or not.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    failures: VecDeque<Instant>,
}

impl LoginLimiter {
    /// How long logins stay locked, if they are at `now`.
    pub fn locked_for(&mut self, now: Instant) -> Option<Duration> {
        while self.failures.front().is_some_and(|&at| now.saturating_duration_since(at) >= LOGIN_WINDOW) {
            self.failures.pop_front();
        }
        (self.failures.len() >= MAX_FAILED_LOGINS)
            .then(|| self.failures.front().map_or(Duration::ZERO, |&oldest| LOGIN_WINDOW - (now - oldest)))
    }

    /// Records a login with a wrong token at `now`.
    pub fn failed(&mut self, now: Instant) {
        self.failures.push_back(now);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_token_file_holds_one_line_of_letters_and_digits() {
        let token = "a".repeat(64);
        assert_eq!(parse_token(&format!("{token}\n")), Ok(token));
        assert_eq!(parse_token(""), Err("empty"));
        assert_eq!(parse_token("short"), Err("of the wrong length"));
        assert_eq!(parse_token(&format!("{}\n{}", "a".repeat(40), "b".repeat(40))), Err("more than one line"));
        assert_eq!(parse_token(&format!("{}!", "a".repeat(40))), Err("not letters and digits"));
    }

    #[test]
    fn a_missing_token_file_is_created_private_and_then_read_back() {
        use std::os::unix::fs::PermissionsExt as _;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state/console-token");
        let token = load_or_create_token(&path).unwrap();
        assert_eq!(token.len(), 64);
        assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
        assert_eq!(load_or_create_token(&path).unwrap(), token, "the same token next time");
        std::fs::write(&path, "oops").unwrap();
        let error = load_or_create_token(&path).unwrap_err().to_string();
        assert!(error.contains("console-token is of the wrong length: expected 32 to 128"), "{error}");
    }

    #[test]
    fn secrets_compare_whole() {
        assert!(same_secret("abc", "abc"));
        assert!(!same_secret("abd", "abc"));
        assert!(!same_secret("ab", "abc"));
        assert!(!same_secret("", "abc"));
    }

    #[tokio::test(start_paused = true)]
    async fn five_failed_logins_in_a_minute_lock_logging_in_until_the_first_is_a_minute_old() {
        let mut limiter = LoginLimiter::default();
        for _ in 0..MAX_FAILED_LOGINS {
            assert_eq!(limiter.locked_for(Instant::now()), None);
            limiter.failed(Instant::now());
            tokio::time::advance(Duration::from_secs(10)).await;
        }
        assert_eq!(limiter.locked_for(Instant::now()), Some(Duration::from_secs(10)));
        tokio::time::advance(Duration::from_secs(10)).await;
        assert_eq!(limiter.locked_for(Instant::now()), None, "the first failure left the window");
    }

    #[tokio::test(start_paused = true)]
    async fn sessions_end_when_idle_closed_or_pushed_out_by_newer_ones() {
        let mut sessions = Sessions::default();
        sessions.open("a".into(), "csrf-a".into(), Instant::now());
        assert_eq!(sessions.touch("a", Instant::now()).map(|s| s.csrf), Some("csrf-a".into()));
        assert_eq!(sessions.touch("b", Instant::now()), None);
        tokio::time::advance(SESSION_IDLE - Duration::from_secs(1)).await;
        assert!(sessions.touch("a", Instant::now()).is_some(), "used again just in time");
        tokio::time::advance(SESSION_IDLE).await;
        assert_eq!(sessions.touch("a", Instant::now()), None, "idle too long");
        for n in 0..=MAX_SESSIONS {
            sessions.open(format!("s{n}"), String::new(), Instant::now());
            tokio::time::advance(Duration::from_secs(1)).await;
        }
        assert_eq!(sessions.touch("s0", Instant::now()), None, "the least recently used made room");
        assert!(sessions.touch("s1", Instant::now()).is_some());
        sessions.close("s1");
        assert_eq!(sessions.touch("s1", Instant::now()), None);
    }

    proptest! {
        #[test]
        fn any_token_text_parses_or_is_refused_without_panicking(text in "\\PC{0,200}") {
            if let Ok(token) = parse_token(&text) {
                prop_assert!(token.chars().all(|c| c.is_ascii_alphanumeric()));
            }
        }
    }
}
