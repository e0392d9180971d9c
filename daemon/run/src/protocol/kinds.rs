//! Which experiment a protocol file describes. Every file may name its kind with a top-level
//! `kind = "kovacs" | "step-down" | "manifold"`; a file without one is a Kovacs protocol, so
//! that files written before the other kinds existed keep their meaning.

use super::config::{Protocol, ProtocolError};
use super::family::FamilyProtocol;
use serde::Deserialize;
use std::path::Path;
use std::sync::Arc;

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

/// The protocols embedded in the binary, by name.
pub const NAMED_PROTOCOLS: [&str; 2] = ["paper-simulation", "paper-experiment"];

/// A validated protocol of any kind: what the executor, the CLI and the service take.
#[derive(Debug, Clone)]
pub enum AnyProtocol {
    Kovacs(Arc<Protocol>),
    /// Step-down or manifold (see [`FamilyProtocol::kind`]).
    Family(Arc<FamilyProtocol>),
}

impl AnyProtocol {
    /// The protocol text of any kind, read by its kind's own parser.
    pub fn from_toml(text: &str, origin: &str) -> Result<AnyProtocol, ProtocolError> {
        Ok(match ProtocolKind::of_toml(text, origin)? {
            ProtocolKind::Kovacs => {
                AnyProtocol::Kovacs(Arc::new(Protocol::from_toml(text, origin)?))
            }
            _ => AnyProtocol::Family(Arc::new(FamilyProtocol::from_toml(text, origin)?)),
        })
    }

    pub fn load(path: &Path) -> Result<AnyProtocol, ProtocolError> {
        AnyProtocol::from_toml(
            &super::config::read_file(path)?,
            &path.display().to_string(),
        )
    }

    /// An embedded protocol by name (see [`NAMED_PROTOCOLS`]).
    pub fn named(name: &str) -> Option<AnyProtocol> {
        Protocol::named(name).map(|p| AnyProtocol::Kovacs(Arc::new(p)))
    }

    pub fn kind(&self) -> ProtocolKind {
        match self {
            AnyProtocol::Kovacs(_) => ProtocolKind::Kovacs,
            AnyProtocol::Family(f) => f.kind,
        }
    }

    pub fn name(&self) -> &str {
        match self {
            AnyProtocol::Kovacs(p) => &p.name,
            AnyProtocol::Family(f) => &f.name,
        }
    }

    pub fn description(&self) -> &str {
        match self {
            AnyProtocol::Kovacs(p) => &p.description,
            AnyProtocol::Family(f) => &f.description,
        }
    }

    /// The file text, recorded with the run.
    pub fn source(&self) -> &str {
        match self {
            AnyProtocol::Kovacs(p) => &p.source,
            AnyProtocol::Family(f) => &f.source,
        }
    }

    /// Realizations per curve.
    pub fn realizations(&self) -> u32 {
        match self {
            AnyProtocol::Kovacs(p) => p.realizations,
            AnyProtocol::Family(f) => f.realizations,
        }
    }

    /// The Kovacs protocol, for what only it has (a split run's phases).
    pub fn as_kovacs(&self) -> Option<&Arc<Protocol>> {
        match self {
            AnyProtocol::Kovacs(p) => Some(p),
            AnyProtocol::Family(_) => None,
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
