//! hrl-agent: the world model shared by both agents, the flat DreamerV3 actor-critic and the
//! hierarchical Director agent, as pure computation on tch tensors.
//!
//! This crate never does I/O beyond reading and writing checkpoint files, never opens a
//! socket and never starts a process.
