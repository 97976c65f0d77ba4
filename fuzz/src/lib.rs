//! What the fuzz targets share: how an input's first byte picks the mode.

use hrl_replay::envelope::Envelope;

/// The bytes to decode from a fuzz input: its first byte picks the mode, the rest is the
/// frame. Even: the rest as it is (so the envelope checks are fuzzed). Odd: the rest with a
/// valid `envelope` written over its first 24 bytes (magic, version, length, CRC), so the
/// fuzzer gets past the CRC to the sizes, the sections and the values. `None` for an empty
/// input.
pub fn frame(data: &[u8], envelope: &Envelope) -> Option<Vec<u8>> {
    let (&mode, rest) = data.split_first()?;
    let mut bytes = rest.to_vec();
    if mode % 2 == 1 && bytes.len() >= 24 {
        envelope.open(&mut bytes);
        envelope.seal(&mut bytes);
    }
    Some(bytes)
}
