//! hrl-actor: drives a vector of `hrl_envs` environments (Python, dm_control) from Rust
//! through pyo3, runs policy inference with the latest parameters and writes trajectory
//! chunks to replay (the `hrl-actor` binary: [`actor_loop`], [`chunker`], [`ActorConfig`]);
//! and evaluates a checkpoint zero-shot on a task's evaluation suite (`hrl-eval`: [`eval`]).
//!
//! The bridge is deliberately thin: one Python call per env per step, and the pixels of each
//! step copied once, straight from the numpy array into a preallocated struct-of-arrays
//! buffer ([`StepBuffers`]). It never trains anything.

pub mod actor_loop;
pub mod chunker;
pub mod config;
mod envvec;
mod error;
pub mod eval;
mod python;

pub use config::{ActorConfig, EnvsSection, ParamsSubscription};
pub use envvec::{EnvSpec, EnvVec, StepBuffers, TopDown, IMAGE_BYTES, IMAGE_SHAPE};
pub use error::EnvError;
pub use python::import_hrl_envs;
