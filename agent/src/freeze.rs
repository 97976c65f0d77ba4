//! Freeze masks: the set of components whose parameters are in no optimizer.
//!
//! Fine-tuning experiments of the paper freeze parts of a pretrained agent (e.g. the world
//! model and the manager). A frozen component gets no gradient computed for it and no update;
//! its optimizer state is kept as it was, so unfreezing later resumes where it stopped.

use std::collections::BTreeSet;

use crate::config::AgentKind;
use crate::error::ConfigError;

#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FreezeMask {
    frozen: BTreeSet<&'static str>,
}

impl FreezeMask {
    /// A mask over the components of `agent`; an unknown name is an error listing the allowed.
    pub fn new<S: AsRef<str>>(agent: AgentKind, names: &[S]) -> Result<FreezeMask, ConfigError> {
        let allowed = agent.components();
        let mut frozen = BTreeSet::new();
        for name in names {
            let name = name.as_ref();
            let component = allowed.iter().find(|c| **c == name).ok_or_else(|| {
                ConfigError::UnknownComponent {
                    name: name.to_string(),
                    agent: agent.name(),
                    allowed: allowed.to_vec(),
                }
            })?;
            frozen.insert(*component);
        }
        Ok(FreezeMask { frozen })
    }

    pub fn is_frozen(&self, component: &str) -> bool {
        self.frozen.contains(component)
    }

    /// The frozen component names, sorted.
    pub fn names(&self) -> Vec<String> {
        self.frozen.iter().map(|s| s.to_string()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_accepts_the_agents_components_and_rejects_others() {
        let mask = FreezeMask::new(AgentKind::Director, &["wm", "manager"]).unwrap();
        assert!(mask.is_frozen("wm") && mask.is_frozen("manager") && !mask.is_frozen("worker"));
        let err = FreezeMask::new(AgentKind::Dreamerv3, &["manager"]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown component 'manager' in freeze mask; a dreamerv3 agent has: wm, actor, critic"
        );
    }
}
