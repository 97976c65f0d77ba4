//! Tables: what replay holds in memory and how it is sampled.
//!
//! A [`table::Table`] composes a [`sampler`], a [`remover`] and a [`rate_limiter`] over a
//! [`store`] of chunks; [`sequences`] remembers each actor's accepted sequence numbers,
//! [`episodes`] the episodes the actors finished, [`stats`] the counters; [`batch`] copies
//! sampled spans into a batch.

pub mod batch;
pub mod episodes;
pub mod rate_limiter;
pub mod remover;
pub mod sampler;
pub mod sequences;
pub mod stats;
pub mod store;
pub mod table;
