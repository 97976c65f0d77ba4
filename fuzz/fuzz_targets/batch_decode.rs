//! `decode_batch` (what a learner runs on every sampled batch) on untrusted bytes: it must
//! never panic, and whatever it accepts must encode back to the same bytes' meaning.
//!
//! The first input byte picks how the rest is used, as in `chunk_decode`: even, as it is;
//! odd, with a valid envelope written over its first 24 bytes.
#![no_main]

use hrl_agent::Batch;
use hrl_replay::batch_layout::{BATCH_HEADER_BYTES, BATCH_LAYOUT_VERSION, BATCH_MAGIC};
use hrl_replay::envelope::Envelope;
use hrl_replay::{decode_batch, decode_batch_into, encode_batch};
use libfuzzer_sys::fuzz_target;

const ENVELOPE: Envelope = Envelope {
    magic: BATCH_MAGIC,
    version: BATCH_LAYOUT_VERSION,
    header_bytes: BATCH_HEADER_BYTES,
};

fuzz_target!(|data: &[u8]| {
    let Some(bytes) = hrl_replay_fuzz::frame(data, &ENVELOPE) else {
        return;
    };
    match decode_batch(&bytes) {
        Ok(batch) => {
            // Encoding is canonical (padding zeroed), so compare re-encodings, which also
            // holds for float bit patterns that compare unequal (NaN).
            let encoded = encode_batch(&batch);
            let again = decode_batch(&encoded).expect("an accepted batch re-encodes validly");
            assert_eq!(
                encode_batch(&again),
                encoded,
                "encode(decode(encode(b))) == encode(b)"
            );
            // The reusing decoder agrees with the allocating one.
            let mut reused = Batch::zeros(1, 1, 1, 1);
            decode_batch_into(&bytes, &mut reused).expect("decode_batch_into accepts it too");
            assert_eq!(encode_batch(&reused), encoded);
        }
        Err(_) => {
            // The reusing decoder refuses it too, without panicking, into any prior shape.
            let mut out = Batch::zeros(2, 3, 4, 2);
            assert!(decode_batch_into(&bytes, &mut out).is_err());
        }
    }
});
