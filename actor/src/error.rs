//! Errors of the env bridge. A Python exception keeps its type name and message, so that a
//! `ValueError: unknown task 'walker_sped'; known: ...` from `hrl_envs` reaches the user intact.

use pyo3::types::PyTypeMethods;
use pyo3::{PyErr, Python};

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// `hrl_envs` raised: `call` says which bridge call, `kind` the exception type.
    #[error("{call} failed: {kind}: {message}")]
    Python {
        call: &'static str,
        kind: String,
        message: String,
    },
    /// The actions passed to `EnvVec::step` do not match `num_envs * action_size`.
    #[error("actions have {got} values; expected num_envs ({num_envs}) x action_size ({action_size}) = {}", num_envs * action_size)]
    ActionShape {
        got: usize,
        num_envs: usize,
        action_size: usize,
    },
    /// An observation from Python did not have the shape or type the bridge requires.
    #[error("env {env} returned a bad '{key}': {problem}")]
    BadObservation {
        env: usize,
        key: &'static str,
        problem: String,
    },
    /// `EnvVec::new` was asked for zero environments.
    #[error("an EnvVec needs at least one environment (num_envs = 0)")]
    NoEnvs,
    /// `step` was called before the first `reset`.
    #[error("EnvVec::step called before EnvVec::reset")]
    NotReset,
}

impl EnvError {
    /// Converts a Python exception raised during `call`, keeping its type and message.
    pub(crate) fn python(py: Python<'_>, call: &'static str, err: PyErr) -> Self {
        let kind = err
            .get_type(py)
            .name()
            .map(|n| n.to_string())
            .unwrap_or_else(|_| "Exception".to_string());
        let message = err.value(py).to_string();
        EnvError::Python {
            call,
            kind,
            message,
        }
    }
}
