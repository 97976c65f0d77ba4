//! hrl-actor: drives a vector of `hrl_envs` environments (Python, dm_control) from Rust
//! through pyo3, and (with the data-plane issue) runs policy inference and writes trajectory
//! chunks to replay.
//!
//! The bridge is deliberately thin: one Python call per env per step, and the pixels of each
//! step copied once, straight from the numpy array into a preallocated struct-of-arrays
//! buffer ([`StepBuffers`]). It never trains anything.

mod envvec;
mod error;
mod python;

pub use envvec::{EnvSpec, EnvVec, StepBuffers, IMAGE_BYTES, IMAGE_SHAPE};
pub use error::EnvError;
pub use python::import_hrl_envs;
