//! Cleaning a whisper transcript before anyone acts on it.
//!
//! Removed: bracketed markers (`[BLANK_AUDIO]`, `[Music]`, timestamps), parenthesised or starred
//! noise (`(sniffing)`, `*laughs*`), the repetition loops whisper falls into on noise ("go go go go
//! go" keeps two), and the echo of a whole sentence on short clips ("turn left turn left" keeps
//! one). What is left is trimmed and its whitespace collapsed; too short a text is nothing. (The original removed only square brackets, so "(music)" reached the agent.)

/// The cleaned transcript, or `None` when nothing of it is speech.
pub fn clean(raw: &str, min_chars: usize) -> Option<String> {
    let mut text = String::with_capacity(raw.len());
    let mut closing: Option<char> = None;
    for c in raw.chars() {
        match closing {
            Some(end) if c == end => closing = None,
            Some(_) => {}
            None => match c {
                '[' => closing = Some(']'),
                '(' => closing = Some(')'),
                '*' => closing = Some('*'),
                _ => text.push(c),
            },
        }
    }
    let words: Vec<&str> = text.split_whitespace().collect();
    let kept = without_echo(without_loops(&words));
    let cleaned = kept.join(" ");
    let letters = cleaned.chars().filter(|c| c.is_alphanumeric()).count();
    (letters >= min_chars.max(1)).then_some(cleaned)
}

/// The whole sentence said twice ("botronka is waking up botronka is waking up"), perhaps with the
/// start of a third cut off by the token cap ("wake up, botronka. wake up, botronka. wake up,"):
/// whisper's echo on short clips, kept once. Phrases of one word ("stop stop") are left as they
/// were said.
fn without_echo(words: Vec<&str>) -> Vec<&str> {
    let key = |word: &str| word.trim_matches(|c: char| !c.is_alphanumeric()).to_lowercase();
    let period = (2..=words.len() / 2)
        .find(|&n| words.iter().enumerate().skip(n).all(|(at, word)| key(word) == key(words[at % n])));
    match period {
        Some(n) => words[..n].to_vec(),
        None => words,
    }
}

/// Keeps two of a word or a phrase of up to three words repeated more than twice in a row.
fn without_loops<'a>(words: &[&'a str]) -> Vec<&'a str> {
    let key = |word: &str| word.trim_matches(|c: char| !c.is_alphanumeric()).to_lowercase();
    let same = |a: &[&str], b: &[&str]| a.iter().zip(b).all(|(x, y)| key(x) == key(y));
    let mut words = words.to_vec();
    for n in 1..=3 {
        let mut kept = Vec::with_capacity(words.len());
        let mut at = 0;
        while at < words.len() {
            let mut repeats = 1;
            while at + (repeats + 1) * n <= words.len()
                && same(&words[at..at + n], &words[at + repeats * n..at + (repeats + 1) * n])
            {
                repeats += 1;
            }
            if repeats > 2 {
                kept.extend_from_slice(&words[at..at + 2 * n]);
                at += repeats * n;
            } else {
                kept.push(words[at]);
                at += 1;
            }
        }
        words = kept;
    }
    words
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn markers_and_noise_are_removed() {
        assert_eq!(clean(" [BLANK_AUDIO] ", 2), None);
        assert_eq!(clean("[00:00.000 --> 00:02.000]  Move forward.", 2).as_deref(), Some("Move forward."));
        assert_eq!(clean("(music) hello botronka", 2).as_deref(), Some("hello botronka"));
        assert_eq!(clean("*laughs* turn left", 2).as_deref(), Some("turn left"));
        assert_eq!(clean("(sniffing)", 2), None);
        assert_eq!(clean("a", 2), None);
    }

    #[test]
    fn repetition_loops_keep_two() {
        assert_eq!(clean("go go go go go", 2).as_deref(), Some("go go"));
        // The loop keeps two, and two of a whole phrase are an echo: once.
        assert_eq!(clean("thank you thank you thank you thank you", 2).as_deref(), Some("thank you"));
        assert_eq!(clean("move it move it move it now", 2).as_deref(), Some("move it move it now"));
        assert_eq!(clean("stop, stop", 2).as_deref(), Some("stop, stop"));
        assert_eq!(clean("move forward for two seconds", 2).as_deref(), Some("move forward for two seconds"));
    }

    #[test]
    fn a_sentence_echoed_whole_is_kept_once() {
        let echo = "Botronka is waking up. Botronka is waking up.";
        assert_eq!(clean(echo, 2).as_deref(), Some("Botronka is waking up."));
        assert_eq!(clean("Hi, who are you? Hi, who are you?", 2).as_deref(), Some("Hi, who are you?"));
        assert_eq!(clean("turn left, turn right", 2).as_deref(), Some("turn left, turn right"));
        let cut = "Wake up, Botronka. Wake up, Botronka. Wake up,";
        assert_eq!(clean(cut, 2).as_deref(), Some("Wake up, Botronka."), "a third echo cut off by the token cap");
        assert_eq!(clean("left right left", 2).as_deref(), Some("left right left"), "no whole repeat: as said");
    }

    proptest! {
        #[test]
        fn cleaning_never_panics_and_never_grows(text in "\\PC{0,80}") {
            if let Some(cleaned) = clean(&text, 2) {
                prop_assert!(cleaned.chars().count() <= text.chars().count());
                prop_assert_eq!(cleaned.trim(), cleaned.as_str());
            }
        }
    }
}
