//! Which experiment a protocol file describes. Every file may name its kind with a top-level
//! `kind = "kovacs" | "step-down" | "manifold"`; a file without one is a Kovacs protocol, so
//! that files written before the other kinds existed keep their meaning.

use super::config::ProtocolError;
use serde::Deserialize;

/// The experiments `kovacsd run` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProtocolKind {
    /// The five steps of Appendix C (Fig. 3).
    Kovacs,
    /// Several Gamma_0 quenched to one Gamma_s, collapsed by time shifts (Fig. 4a).
    StepDown,
    /// Several Gamma_0, above and below Gamma_s, relaxing onto one Tz(T) (Fig. 4b).
    Manifold,
}

impl ProtocolKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ProtocolKind::Kovacs => "kovacs",
            ProtocolKind::StepDown => "step-down",
            ProtocolKind::Manifold => "manifold",
        }
    }

    /// The kind of the protocol text, read before the rest of the file so that each kind's
    /// own parser can refuse what it does not know.
    pub fn of_toml(text: &str, origin: &str) -> Result<ProtocolKind, ProtocolError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        match table.get("kind") {
            None => Ok(ProtocolKind::Kovacs),
            Some(toml::Value::String(s)) => match s.as_str() {
                "kovacs" => Ok(ProtocolKind::Kovacs),
                "step-down" => Ok(ProtocolKind::StepDown),
                "manifold" => Ok(ProtocolKind::Manifold),
                other => Err(ProtocolError::Invalid {
                    origin: origin.to_string(),
                    field: "kind".into(),
                    message: format!(
                        "= \"{other}\" is not a protocol kind (kovacs, step-down, manifold)"
                    ),
                }),
            },
            Some(v) => Err(ProtocolError::Invalid {
                origin: origin.to_string(),
                field: "kind".into(),
                message: format!("must be a string (kovacs, step-down, manifold), got {v}"),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::config::PAPER_SIMULATION;

    #[test]
    fn a_file_without_kind_is_kovacs() {
        assert_eq!(
            ProtocolKind::of_toml(PAPER_SIMULATION, "t").unwrap(),
            ProtocolKind::Kovacs
        );
        let text = format!("kind = \"kovacs\"\n{PAPER_SIMULATION}");
        assert_eq!(
            ProtocolKind::of_toml(&text, "t").unwrap(),
            ProtocolKind::Kovacs
        );
        // And the Kovacs parser accepts the explicit kind.
        crate::protocol::Protocol::from_toml(&text, "t").unwrap();
    }

    #[test]
    fn other_kinds_and_bad_kinds() {
        let k = |s: &str| ProtocolKind::of_toml(s, "t");
        assert_eq!(k("kind = \"step-down\"").unwrap(), ProtocolKind::StepDown);
        assert_eq!(k("kind = \"manifold\"").unwrap(), ProtocolKind::Manifold);
        let e = k("kind = \"kovac\"").unwrap_err().to_string();
        assert!(e.contains("`kind`") && e.contains("kovac"), "{e}");
        let e = k("kind = 3").unwrap_err().to_string();
        assert!(e.contains("`kind`"), "{e}");
        let text = format!("kind = \"manifold\"\n{PAPER_SIMULATION}");
        let e = crate::protocol::Protocol::from_toml(&text, "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`kind`"), "{e}");
    }
}
