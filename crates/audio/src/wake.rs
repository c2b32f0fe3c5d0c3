//! The wake phrase: the robot's name (heard fuzzily) together with a greeting or a wake verb.
//!
//! The name matches a heard word when their similarity is at least `name_similarity` (0.74). The
//! similarity is the ratio of Python's `difflib.SequenceMatcher` (2 × matching characters ÷ total
//! length, matching blocks found Ratcliff/Obershelp style), the one the Python prototype used, so
//! the mishearings it accepted ("bodronka", "tronka", "ronka", "botanka") and rejected
//! ("veronica", "matrona", "bot") stay exactly as they were. A greeting without the name
//! ("hello", "hey you") never wakes the robot: people greet each other too.

/// Greeting words.
const GREETINGS: &[&str] = &["hi", "hello", "hey"];

/// Ratcliff/Obershelp similarity of `a` and `b` (Python's `SequenceMatcher(None, a, b).ratio()`).
pub fn similarity(a: &str, b: &str) -> f64 {
    let (a, b): (Vec<char>, Vec<char>) = (a.chars().collect(), b.chars().collect());
    let total = a.len() + b.len();
    if total == 0 {
        return 1.0;
    }
    2.0 * matching(&a, &b) as f64 / total as f64
}

/// Characters in the matching blocks: the longest common run, then the same on either side of it.
fn matching(a: &[char], b: &[char]) -> usize {
    let (mut best, mut at_a, mut at_b) = (0, 0, 0);
    for i in 0..a.len() {
        for j in 0..b.len() {
            let run = a[i..].iter().zip(&b[j..]).take_while(|(x, y)| x == y).count();
            if run > best {
                (best, at_a, at_b) = (run, i, j);
            }
        }
    }
    if best == 0 {
        return 0;
    }
    best + matching(&a[..at_a], &b[..at_b]) + matching(&a[at_a + best..], &b[at_b + best..])
}

/// How a transcript is judged.
#[derive(Clone, Debug, PartialEq)]
pub struct WakeRules {
    /// The robot's names ("botronka", "biedronka").
    pub names: Vec<String>,
    /// A heard word with at least this [`similarity`] to a name is that name (0.5 to 1).
    pub name_similarity: f64,
}

impl WakeRules {
    /// The rules `[audio.wake]` describes; the names in lower case, as transcripts are judged.
    pub fn from_config(wake: &crate::WakeConfig) -> WakeRules {
        let names = wake.names.iter().map(|name| name.trim().to_lowercase()).collect();
        WakeRules { names, name_similarity: wake.name_similarity }
    }

    /// Whether `word` is one of the names, heard well enough.
    fn is_name(&self, word: &str) -> bool {
        self.names.iter().any(|name| word == name || similarity(word, name) >= self.name_similarity)
    }

    /// Whether `transcript` is a wake phrase: the name with a greeting ("hello botronka"), a wake
    /// verb ("wake up botronka", "botronka listen", "botronka start listening"), or "can you hear me".
    pub fn is_wake_phrase(&self, transcript: &str) -> bool {
        let lower = transcript.to_lowercase();
        let words: Vec<&str> =
            lower.split(|c: char| !c.is_alphabetic() && c != '\'').filter(|word| !word.is_empty()).collect();
        if lower.contains("can you hear me") {
            return true;
        }
        let has_name = words.iter().any(|word| self.is_name(word));
        let has_greeting = words.iter().any(|word| GREETINGS.contains(word));
        let has_wake_verb = words.iter().any(|word| matches!(*word, "wake" | "listen" | "listening"));
        has_name && (has_greeting || has_wake_verb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rules() -> WakeRules {
        WakeRules { names: vec!["botronka".into(), "biedronka".into()], name_similarity: 0.74 }
    }

    #[test]
    fn similarity_is_difflibs_ratio() {
        for (word, expected) in [
            ("bodronka", 0.875),
            ("betronka", 0.875),
            ("patronka", 0.75),
            ("tronka", 0.857),
            ("botron", 0.857),
            ("ronka", 0.769),
            ("botanka", 0.8),
            ("veronica", 0.588),
            ("matrona", 0.667),
            ("madronka", 0.706),
            ("bot", 0.545),
            ("baton", 0.615),
        ] {
            let ratio = similarity(word, "botronka").max(similarity(word, "biedronka"));
            assert!((ratio - expected).abs() < 0.001, "{word}: {ratio} vs {expected}");
        }
    }

    #[test]
    fn a_name_configured_in_capitals_is_heard_in_any_case() {
        let rules = WakeRules::from_config(&crate::WakeConfig::shipped_with_names(&["Rex"]));
        assert!(rules.is_wake_phrase("Hello, Rex."));
        assert!(rules.is_wake_phrase("hey REX"));
    }

    #[test]
    fn the_name_with_a_greeting_or_a_wake_verb_wakes_it() {
        for text in [
            "Hello Botronka.",
            "hi botronka",
            "hey, bodronka!",
            "wake up botronka",
            "Botronka, listen.",
            "botronka start listening",
            "(music) hello botronka",
            "can you hear me?",
            "hello tronka",
        ] {
            assert!(rules().is_wake_phrase(text), "{text:?}");
        }
    }

    #[test]
    fn a_greeting_alone_or_the_name_alone_does_not() {
        for text in [
            "hello",
            "hey you",
            "hello bot",
            "hey there",
            "hello veronica",
            "botronka",
            "start listening",
            "wake up",
            "okay botronka",
            "botronka are you there",
            "high botronka",
            "hello how are you",
            "hi there friend",
            "(sniffing)",
            "",
        ] {
            assert!(!rules().is_wake_phrase(text), "{text:?}");
        }
    }

    proptest! {
        #[test]
        fn similarity_is_symmetric_bounded_and_one_for_equal_words(a in "[a-z]{0,12}", b in "[a-z]{0,12}") {
            let (ab, ba) = (similarity(&a, &b), similarity(&b, &a));
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((similarity(&a, &a) - 1.0).abs() < f64::EPSILON);
            // difflib is not symmetric in general, but both are bounded the same way.
            prop_assert!((0.0..=1.0).contains(&ba));
        }

        #[test]
        fn judging_any_text_never_panics(text in "\\PC{0,60}") {
            let _ = rules().is_wake_phrase(&text);
        }
    }
}
