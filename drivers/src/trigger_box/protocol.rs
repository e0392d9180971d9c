//! The trigger box's line protocol as values: the commands the host sends, the replies the box
//! gives, and their text form. Both the driver and the emulator speak through here, so the two
//! cannot drift apart. The table is in the [module documentation](super).

use std::fmt;

/// Error codes of `ERR <code> <text>` replies. The text is for people; the driver keys on the
/// code and reports both.
pub mod codes {
    /// The line is not one of the commands.
    pub const UNKNOWN_COMMAND: u16 = 1;
    /// `FIRE` while the box is not armed: nothing was fired.
    pub const NOT_ARMED: u16 = 2;
    /// The output stage could not drive the TTL edge (shorted or open line); nothing was fired.
    pub const FIRE_FAULT: u16 = 3;
    /// The line was longer than the box's buffer; it was discarded up to its newline.
    pub const LINE_TOO_LONG: u16 = 4;
}

/// What the host asks of the box.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// `ID?`: identity (maker, model, firmware), to check the port is the box.
    Id,
    /// `ARM`: get ready to fire. Idempotent: arming an armed box changes nothing.
    Arm,
    /// `FIRE`: drive the TTL edge now. Not idempotent: every one is a trigger.
    Fire,
    /// `TIME?`: the box's microsecond counter now, for the clock mapping.
    Time,
    /// `STATUS?`: armed or idle.
    Status,
}

impl Command {
    /// Every command, in table order.
    pub const ALL: [Command; 5] = [
        Command::Id,
        Command::Arm,
        Command::Fire,
        Command::Time,
        Command::Status,
    ];

    /// The command as sent, without its newline.
    pub fn wire(self) -> &'static str {
        match self {
            Command::Id => "ID?",
            Command::Arm => "ARM",
            Command::Fire => "FIRE",
            Command::Time => "TIME?",
            Command::Status => "STATUS?",
        }
    }

    /// The command a received line names (what the emulator, and the firmware, do first).
    pub fn parse(line: &str) -> Option<Command> {
        Command::ALL.into_iter().find(|c| c.wire() == line.trim())
    }

    /// Whether sending it twice has the effect of sending it once, so that a lost reply may be
    /// answered by asking again. Only `FIRE` is not: a repeated `FIRE` is a second trigger.
    pub fn is_idempotent(self) -> bool {
        !matches!(self, Command::Fire)
    }

    /// Position in [`Command::ALL`], for per-command counters.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The word after `OK` in the reply to this command: replies name what they answer, so a
    /// stale reply to another command is recognised rather than misread.
    fn tag(self) -> &'static str {
        match self {
            Command::Id => "ID",
            Command::Arm => "ARMED",
            Command::Fire => "FIRED",
            Command::Time => "TIME",
            Command::Status => "STATUS",
        }
    }
}

impl fmt::Display for Command {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.wire())
    }
}

/// Whether the next `FIRE` will fire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum BoxState {
    Armed,
    Idle,
}

/// A successful reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    /// `OK ID <text>`.
    Id(String),
    /// `OK ARMED`.
    Armed,
    /// `OK FIRED <t_us>`: the box counter latched at the TTL edge.
    Fired { t_us: u64 },
    /// `OK TIME <t_us>`: the box counter when the box read the request.
    Time { t_us: u64 },
    /// `OK STATUS ARMED|IDLE`.
    Status(BoxState),
}

impl Reply {
    /// The reply line as the box sends it, without its newline.
    pub fn encode(&self) -> String {
        match self {
            Reply::Id(text) => format!("OK ID {text}"),
            Reply::Armed => "OK ARMED".to_string(),
            Reply::Fired { t_us } => format!("OK FIRED {t_us}"),
            Reply::Time { t_us } => format!("OK TIME {t_us}"),
            Reply::Status(BoxState::Armed) => "OK STATUS ARMED".to_string(),
            Reply::Status(BoxState::Idle) => "OK STATUS IDLE".to_string(),
        }
    }
}

/// An `ERR` reply line, without its newline.
pub fn encode_error(code: u16, text: &str) -> String {
    format!("ERR {code} {text}")
}

/// Why a reply line is not the answer to the command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplyError {
    /// The box understood and said no.
    #[error("the box refused it: ERR {code} {text}")]
    Refused { code: u16, text: String },
    /// A well-formed line, but not an answer to this command (a stale reply, a line the box
    /// sent unasked, noise that happens to be text).
    #[error("unexpected reply \"{line}\" (expected \"OK {expected} ...\")")]
    Unexpected {
        expected: &'static str,
        line: String,
    },
    /// The right kind of answer, but its argument cannot be read.
    #[error("malformed reply \"{line}\": {why}")]
    Malformed { line: String, why: &'static str },
}

impl ReplyError {
    /// Whether the box said no (as opposed to the line being unreadable).
    pub fn is_refusal(&self) -> bool {
        matches!(self, ReplyError::Refused { .. })
    }
}

/// Reads `line` (without its newline) as the reply to `cmd`.
pub fn parse_reply(cmd: Command, line: &str) -> Result<Reply, ReplyError> {
    let quoted = || escape(line.as_bytes());
    if let Some(rest) = line.strip_prefix("ERR ") {
        let (code, text) = rest.split_once(' ').unwrap_or((rest, ""));
        return match digits(code).and_then(|c| u16::try_from(c).ok()) {
            Some(code) => Err(ReplyError::Refused {
                code,
                text: text.to_string(),
            }),
            None => Err(ReplyError::Malformed {
                line: quoted(),
                why: "the error code is not a number",
            }),
        };
    }
    let unexpected = || ReplyError::Unexpected {
        expected: cmd.tag(),
        line: quoted(),
    };
    let rest = line
        .strip_prefix("OK ")
        .and_then(|r| r.strip_prefix(cmd.tag()))
        .ok_or_else(unexpected)?;
    // The tag must be a whole word: "OK TIMER 5" is not "OK TIME".
    let arg = match rest.strip_prefix(' ') {
        Some(arg) => arg,
        None if rest.is_empty() => "",
        None => return Err(unexpected()),
    };
    let malformed = |why| ReplyError::Malformed {
        line: quoted(),
        why,
    };
    match cmd {
        Command::Id if arg.trim().is_empty() => Err(malformed("the identity is empty")),
        Command::Id => Ok(Reply::Id(arg.trim().to_string())),
        Command::Arm if arg.is_empty() => Ok(Reply::Armed),
        Command::Arm => Err(malformed("nothing may follow OK ARMED")),
        Command::Fire => counter(arg)
            .map(|t_us| Reply::Fired { t_us })
            .ok_or_else(|| malformed("the fire time is not a microsecond count")),
        Command::Time => counter(arg)
            .map(|t_us| Reply::Time { t_us })
            .ok_or_else(|| malformed("the box time is not a microsecond count")),
        Command::Status => match arg {
            "ARMED" => Ok(Reply::Status(BoxState::Armed)),
            "IDLE" => Ok(Reply::Status(BoxState::Idle)),
            _ => Err(malformed("the state is neither ARMED nor IDLE")),
        },
    }
}

/// A decimal counter value: digits only (no sign, no spaces), fitting in a u64.
fn counter(arg: &str) -> Option<u64> {
    digits(arg)
}

fn digits(s: &str) -> Option<u64> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

/// Bytes as printable ASCII, with quotes, backslashes, control and non-ASCII bytes escaped
/// (`\xff`, `\n`): what an error message quotes of a line, so that garbage stays readable and
/// cannot break the log line it lands in.
pub fn escape(bytes: &[u8]) -> String {
    bytes.escape_ascii().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_reply_parses_back_from_its_encoding() {
        let cases = [
            (Command::Id, Reply::Id("KOVACS-TRIGGER 1.0 SN7".into())),
            (Command::Arm, Reply::Armed),
            (Command::Fire, Reply::Fired { t_us: 12_345_678 }),
            (Command::Time, Reply::Time { t_us: u64::MAX }),
            (Command::Status, Reply::Status(BoxState::Armed)),
            (Command::Status, Reply::Status(BoxState::Idle)),
        ];
        for (cmd, reply) in cases {
            assert_eq!(parse_reply(cmd, &reply.encode()), Ok(reply));
        }
    }

    #[test]
    fn err_lines_are_refusals_with_code_and_text() {
        let e = parse_reply(Command::Fire, &encode_error(codes::NOT_ARMED, "NOT ARMED"));
        assert_eq!(
            e,
            Err(ReplyError::Refused {
                code: 2,
                text: "NOT ARMED".into()
            })
        );
        assert!(e.unwrap_err().is_refusal());
        assert!(matches!(
            parse_reply(Command::Fire, "ERR x NOT ARMED"),
            Err(ReplyError::Malformed { .. })
        ));
    }

    #[test]
    fn a_reply_to_another_command_is_unexpected() {
        for line in ["OK TIME 5", "OK TIMER 5", "HELLO", "", "OK", "ok fired 5"] {
            let e = parse_reply(Command::Fire, line).unwrap_err();
            assert!(matches!(e, ReplyError::Unexpected { .. }), "{line:?}: {e}");
        }
    }

    #[test]
    fn bad_arguments_are_malformed() {
        for (cmd, line) in [
            (Command::Fire, "OK FIRED"),
            (Command::Fire, "OK FIRED +5"),
            (Command::Fire, "OK FIRED -5"),
            (Command::Fire, "OK FIRED 5 6"),
            (Command::Time, "OK TIME 99999999999999999999999"),
            (Command::Status, "OK STATUS MAYBE"),
            (Command::Arm, "OK ARMED NOW"),
            (Command::Id, "OK ID  "),
        ] {
            let e = parse_reply(cmd, line).unwrap_err();
            assert!(matches!(e, ReplyError::Malformed { .. }), "{line:?}: {e}");
        }
    }

    #[test]
    fn commands_round_trip_and_only_fire_is_not_idempotent() {
        for c in Command::ALL {
            assert_eq!(Command::parse(c.wire()), Some(c));
            assert_eq!(Command::ALL[c.index()], c);
            assert_eq!(c.is_idempotent(), c != Command::Fire);
        }
        assert_eq!(Command::parse("FIRE!"), None);
    }

    #[test]
    fn escape_quotes_garbage_readably() {
        assert_eq!(escape(b"\xff\x00OK \"x\"\n"), r#"\xff\x00OK \"x\"\n"#);
    }
}
