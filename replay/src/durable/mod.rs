//! The durable store: the append-only, CRC32C-checked segment log of each table that makes an
//! acknowledged chunk survive a crash ([`log`]).

pub mod log;
