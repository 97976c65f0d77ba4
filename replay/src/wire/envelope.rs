//! The framing both wire formats share: the first 24 bytes of a chunk
//! ([`crate::chunk`]) and of a batch ([`crate::batch_layout`]), and the little-endian byte
//! helpers both bodies are written and read with.
//!
//! Why this exists: the chunk and the batch layouts each wrote their own magic, version,
//! length and CRC checks and their own `put_*`/`get_*` helpers (issue 15 item 6). One
//! envelope keeps the order of checks, and so the error a damaged frame gets, the same for
//! both.
//!
//! ```text
//! offset 0   magic, 8 bytes ("HRLCHUNK", "HRLBATCH")
//! offset 8   layout version, u32 LE
//! offset 12  CRC32C of bytes [16, total_len), u32 LE
//! offset 16  total_len, u64 LE (the whole frame, header included)
//! offset 24  the format's own header, then its body
//! ```

/// Where the CRC is stored, and where the bytes it covers begin.
pub const CRC_OFFSET: usize = 12;
pub const CRC_COVERS_FROM: usize = 16;

/// One format's envelope: its magic, the version this build reads and writes, and the length
/// of its fixed header (the envelope's 24 bytes included).
#[derive(Clone, Copy, Debug)]
pub struct Envelope {
    pub magic: [u8; 8],
    pub version: u32,
    pub header_bytes: usize,
}

/// Why a frame's envelope does not hold.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EnvelopeError {
    Truncated {
        expected: u64,
        got: u64,
    },
    BadMagic {
        found: [u8; 8],
    },
    UnsupportedVersion {
        found: u32,
        supported: u32,
    },
    /// `total_len` is less than the bytes given.
    TrailingBytes {
        total_len: u64,
        got: u64,
    },
    CrcMismatch {
        expected: u32,
        got: u32,
    },
}

impl Envelope {
    /// Checks untrusted `bytes`, in this order: magic (when 8 bytes are there to compare),
    /// the fixed header's length, version, `total_len` against the length given, CRC.
    /// Never panics.
    pub fn check(&self, bytes: &[u8]) -> Result<(), EnvelopeError> {
        let got = bytes.len() as u64;
        if bytes.len() >= self.magic.len() && bytes[..self.magic.len()] != self.magic {
            let mut found = [0u8; 8];
            found.copy_from_slice(&bytes[..8]);
            return Err(EnvelopeError::BadMagic { found });
        }
        if bytes.len() < self.header_bytes {
            return Err(EnvelopeError::Truncated {
                expected: self.header_bytes as u64,
                got,
            });
        }
        let version = get_u32(bytes, 8);
        if version != self.version {
            return Err(EnvelopeError::UnsupportedVersion {
                found: version,
                supported: self.version,
            });
        }
        let total_len = get_u64(bytes, 16);
        if got < total_len {
            return Err(EnvelopeError::Truncated {
                expected: total_len,
                got,
            });
        }
        if got > total_len {
            return Err(EnvelopeError::TrailingBytes { total_len, got });
        }
        let expected = get_u32(bytes, CRC_OFFSET);
        let actual = crc32c::crc32c(&bytes[CRC_COVERS_FROM..]);
        if expected != actual {
            return Err(EnvelopeError::CrcMismatch {
                expected,
                got: actual,
            });
        }
        Ok(())
    }

    /// Writes magic, version and `total_len = out.len()`; call before the format writes its
    /// own header and body.
    pub fn open(&self, out: &mut [u8]) {
        out[0..8].copy_from_slice(&self.magic);
        put_u32(out, 8, self.version);
        put_u64(out, 16, out.len() as u64);
    }

    /// Writes the CRC over everything after it; call once the frame is complete.
    pub fn seal(&self, out: &mut [u8]) {
        let crc = crc32c::crc32c(&out[CRC_COVERS_FROM..]);
        put_u32(out, CRC_OFFSET, crc);
    }
}

pub fn put_u32(out: &mut [u8], at: usize, v: u32) {
    out[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

pub fn put_u64(out: &mut [u8], at: usize, v: u64) {
    out[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

pub fn put_f32s(out: &mut [u8], values: &[f32]) {
    for (dst, v) in out.chunks_exact_mut(4).zip(values) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
}

pub fn put_u64s(out: &mut [u8], values: &[u64]) {
    for (dst, v) in out.chunks_exact_mut(8).zip(values) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
}

/// Callers guarantee `at + 4 <= bytes.len()` (the fixed header was length-checked).
pub fn get_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// Callers guarantee `at + 8 <= bytes.len()`.
pub fn get_u64(bytes: &[u8], at: usize) -> u64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&bytes[at..at + 8]);
    u64::from_le_bytes(b)
}

/// The first `n` little-endian f32 of `bytes`, appended to `dst` after clearing it.
pub fn get_f32s_into(dst: &mut Vec<f32>, bytes: &[u8], n: usize) {
    dst.clear();
    dst.extend(
        bytes[..n * 4]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
    );
}

/// The first `n` little-endian u64 of `bytes`.
pub fn get_u64s(bytes: &[u8], n: usize) -> Vec<u64> {
    bytes[..n * 8]
        .chunks_exact(8)
        .map(|b| u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST: Envelope = Envelope {
        magic: *b"HRLTESTS",
        version: 3,
        header_bytes: 24,
    };

    fn frame(body: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; 24 + body.len()];
        TEST.open(&mut out);
        out[24..].copy_from_slice(body);
        TEST.seal(&mut out);
        out
    }

    #[test]
    fn a_sealed_frame_checks_and_each_damage_gets_its_own_error_in_order() {
        let good = frame(b"payload!");
        assert_eq!(TEST.check(&good), Ok(()));
        let mut magic = good.clone();
        magic[0] = b'X';
        assert!(matches!(
            TEST.check(&magic),
            Err(EnvelopeError::BadMagic { .. })
        ));
        assert_eq!(
            TEST.check(&good[..10]),
            Err(EnvelopeError::Truncated {
                expected: 24,
                got: 10
            })
        );
        let mut version = good.clone();
        put_u32(&mut version, 8, 4);
        assert_eq!(
            TEST.check(&version),
            Err(EnvelopeError::UnsupportedVersion {
                found: 4,
                supported: 3
            })
        );
        assert_eq!(
            TEST.check(&good[..30]),
            Err(EnvelopeError::Truncated {
                expected: 32,
                got: 30
            })
        );
        let mut long = good.clone();
        long.push(0);
        assert_eq!(
            TEST.check(&long),
            Err(EnvelopeError::TrailingBytes {
                total_len: 32,
                got: 33
            })
        );
        for at in CRC_COVERS_FROM..good.len() {
            if (16..24).contains(&at) {
                continue; // total_len: a length error first
            }
            let mut flipped = good.clone();
            flipped[at] ^= 0x10;
            assert!(
                matches!(TEST.check(&flipped), Err(EnvelopeError::CrcMismatch { .. })),
                "byte {at}"
            );
        }
    }

    #[test]
    fn byte_helpers_round_trip() {
        let mut out = vec![0u8; 8 + 8 + 12 + 16];
        put_u32(&mut out, 0, 0xdead_beef);
        put_u64(&mut out, 8, u64::MAX - 1);
        put_f32s(&mut out[16..28], &[1.5, -0.0, f32::MIN_POSITIVE]);
        put_u64s(&mut out[28..], &[7, 1 << 60]);
        assert_eq!(get_u32(&out, 0), 0xdead_beef);
        assert_eq!(get_u64(&out, 8), u64::MAX - 1);
        let mut floats = vec![9.0];
        get_f32s_into(&mut floats, &out[16..], 3);
        assert_eq!(floats, [1.5, -0.0, f32::MIN_POSITIVE]);
        assert_eq!(get_u64s(&out[28..], 2), [7, 1 << 60]);
    }
}
