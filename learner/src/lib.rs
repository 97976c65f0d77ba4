//! hrl-learner: samples batches from replay, trains an `hrl-agent` agent with its freeze
//! mask, publishes versioned parameters to actors, checkpoints and resumes, reports metrics.
//!
//! Not implemented yet: this crate is the room for the data-plane issue (issue 5).
