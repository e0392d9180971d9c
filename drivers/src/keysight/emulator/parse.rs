//! Reading SCPI program messages as an instrument does: headers in long or short form, any
//! case, a trailing `?` for queries, comma-separated parameters.

/// One parsed command or query.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Unit {
    /// `*IDN?` and friends.
    pub common: bool,
    /// Header nodes, upper case, without the `?`.
    pub nodes: Vec<String>,
    pub query: bool,
    pub args: Vec<String>,
}

impl Unit {
    /// Parses one program message unit; `None` for an empty one.
    pub(super) fn parse(text: &str) -> Option<Unit> {
        let text = text.trim();
        if text.is_empty() {
            return None;
        }
        let (header, rest) = match text.find(char::is_whitespace) {
            Some(i) => (&text[..i], text[i..].trim()),
            None => (text, ""),
        };
        let (header, query) = match header.strip_suffix('?') {
            Some(h) => (h, true),
            None => (header, false),
        };
        let common = header.starts_with('*');
        let nodes = header
            .trim_start_matches(':')
            .split(':')
            .map(str::to_ascii_uppercase)
            .collect();
        let args = if rest.is_empty() {
            Vec::new()
        } else {
            rest.split(',').map(|a| a.trim().to_owned()).collect()
        };
        Some(Unit {
            common,
            nodes,
            query,
            args,
        })
    }

    /// Whether the header is `pattern` (mnemonics as the manual writes them, `CHANnel`), node
    /// for node. A `#` in the pattern stands for a channel node and is matched by
    /// [`Unit::channel`].
    pub(super) fn is(&self, pattern: &[&str]) -> bool {
        self.nodes.len() == pattern.len()
            && self
                .nodes
                .iter()
                .zip(pattern)
                .all(|(n, p)| *p == "#" || mnemonic(n, p))
    }

    /// The channel number of the first header node, when it is `CHANnel<n>`.
    pub(super) fn channel(&self) -> Option<u8> {
        self.nodes.first().and_then(|n| channel(n))
    }
}

/// Whether `word` (upper case) is `pattern` in its long form or its short form (the
/// pattern's leading capitals).
pub(super) fn mnemonic(word: &str, pattern: &str) -> bool {
    let long = pattern.to_ascii_uppercase();
    let short: String = pattern
        .chars()
        .take_while(|c| c.is_ascii_uppercase() || c.is_ascii_digit())
        .collect();
    word.eq_ignore_ascii_case(&long) || word.eq_ignore_ascii_case(&short)
}

/// `CHANnel2`, `CHAN2`, `chan2` (and `CHAN`, channel 1): the channel, if one of 1 to 4.
pub(super) fn channel(word: &str) -> Option<u8> {
    let digits = word.len() - word.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    let (name, number) = word.split_at(word.len() - digits);
    if !mnemonic(name, "CHANnel") {
        return None;
    }
    let n = if number.is_empty() {
        1
    } else {
        number.parse().ok()?
    };
    (1..=4).contains(&n).then_some(n)
}

/// An SCPI boolean: `ON`, `OFF`, `1`, `0`.
pub(super) fn boolean(arg: &str) -> Option<bool> {
    match arg.to_ascii_uppercase().as_str() {
        "ON" | "1" => Some(true),
        "OFF" | "0" => Some(false),
        _ => None,
    }
}

/// A finite real.
pub(super) fn real(arg: &str) -> Option<f64> {
    arg.parse::<f64>().ok().filter(|x| x.is_finite())
}

/// Which of `choices` (manual mnemonics) `arg` names.
pub(super) fn choice<T: Copy>(arg: &str, choices: &[(&str, T)]) -> Option<T> {
    choices
        .iter()
        .find(|(m, _)| mnemonic(arg, m))
        .map(|&(_, v)| v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_short_and_any_case_headers_match() {
        let u = Unit::parse(":wav:points:mode raw").unwrap();
        assert!(u.is(&["WAVeform", "POINts", "MODE"]));
        assert!(!u.query);
        assert_eq!(u.args, ["raw"]);
        let u = Unit::parse(":WAVeform:PREamble?").unwrap();
        assert!(u.query && u.is(&["WAVeform", "PREamble"]));
        assert!(!u.is(&["WAVeform", "POINts"]));
        let u = Unit::parse("*IDN?").unwrap();
        assert!(u.common && u.query && u.nodes == ["*IDN"]);
        let u = Unit::parse(":CHAN3:SCAL 0.5").unwrap();
        assert_eq!(u.channel(), Some(3));
        assert!(u.is(&["#", "SCALe"]));
        assert!(
            !mnemonic("WAVE", "WAVeform"),
            "only the short and long forms"
        );
        assert_eq!(Unit::parse("   "), None);
        let u = Unit::parse(":DIGitize CHANnel1, CHANnel2").unwrap();
        assert_eq!(u.args, ["CHANnel1", "CHANnel2"]);
    }

    #[test]
    fn channels_and_parameters() {
        assert_eq!(channel("CHANNEL4"), Some(4));
        assert_eq!(channel("CHAN"), Some(1));
        assert_eq!(channel("CHAN5"), None);
        assert_eq!(channel("EXT"), None);
        assert_eq!(boolean("on"), Some(true));
        assert_eq!(real("-2e-3"), Some(-0.002));
        assert_eq!(real("inf"), None);
        assert_eq!(choice("lsbf", &[("LSBFirst", 1), ("MSBFirst", 2)]), Some(1));
    }
}
