//! `Chunk::decode` on untrusted bytes: it must never panic, and whatever it accepts must
//! encode back to bytes that decode to the same chunk.
//!
//! The first input byte picks how the rest is used: even, as it is (so the envelope checks
//! are fuzzed); odd, with a valid envelope written over its first 24 bytes (magic, version,
//! length, CRC), so the fuzzer gets past the CRC to the sizes, the task section and the
//! values.
#![no_main]

use hrl_replay::envelope::Envelope;
use hrl_replay::{Chunk, LAYOUT_VERSION, MAGIC};
use libfuzzer_sys::fuzz_target;

const ENVELOPE: Envelope = Envelope {
    magic: MAGIC,
    version: LAYOUT_VERSION,
    header_bytes: hrl_replay::chunk::FIXED_HEADER_BYTES,
};

fuzz_target!(|data: &[u8]| {
    let Some(bytes) = hrl_replay_fuzz::frame(data, &ENVELOPE) else {
        return;
    };
    let _ = hrl_replay::ChunkId::peek(&bytes);
    if let Ok(chunk) = Chunk::decode(&bytes) {
        let again = Chunk::decode(&chunk.encode()).expect("an accepted chunk re-encodes validly");
        assert_eq!(again, chunk, "decode(encode(chunk)) == chunk");
    }
});
