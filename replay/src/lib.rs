//! hrl-replay: tables of trajectory chunks composed of a sampler, a remover and a rate
//! limiter (after Reverb), an append-only checksummed chunk log, and the iceoryx2 and gRPC
//! front ends through which actors insert and learners sample.
//!
//! Not implemented yet: this crate is the room for the data-plane issue (issue 5).
