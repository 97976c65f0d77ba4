//! The on-disk checkpoint and the in-memory parameter blob: one safetensors file each, all
//! tensors f32, with string metadata (format, agent kind, counters, config TOML, RNG state)
//! and a CRC32 of the tensor data, so that truncation and bit rot are both detected.
//!
//! Loading is two-phase: every expected tensor is checked (present, same shape, nothing
//! extra) before any is copied, so a checkpoint that does not fit leaves the agent unchanged.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::{Device, Kind, Tensor};

use crate::error::{AgentError, CheckpointError};
use crate::optim::Adam;
use crate::params::ParamSet;

/// Format tag of checkpoints (`Agent::save`).
pub const CHECKPOINT_FORMAT: &str = "hrl-agent-checkpoint/1";
/// Format tag of parameter blobs (`Agent::params`).
pub const PARAMS_FORMAT: &str = "hrl-agent-params/1";

const KEY_FORMAT: &str = "format";
const KEY_AGENT: &str = "agent";
const KEY_CRC: &str = "crc32";

/// The tensors of `set` named `prefix/name` (shallow clones: loading into them loads the set).
pub fn prefixed(prefix: &str, set: &ParamSet) -> Vec<(String, Tensor)> {
    set.named()
        .iter()
        .map(|(n, t)| (format!("{prefix}/{n}"), t.shallow_clone()))
        .collect()
}

/// Adam's moments of `set`, named `opt/prefix/{m,v}/name`.
pub fn optimizer_tensors(prefix: &str, set: &ParamSet, opt: &Adam) -> Vec<(String, Tensor)> {
    let mut out = Vec::new();
    for (moment, tensors) in [("m", &opt.m), ("v", &opt.v)] {
        for ((name, _), t) in set.named().iter().zip(tensors) {
            out.push((format!("opt/{prefix}/{moment}/{name}"), t.shallow_clone()));
        }
    }
    out
}

/// A named tensor's bytes, ready for safetensors.
struct Blob {
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &Blob {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn blob(tensor: &Tensor) -> Blob {
    let cpu = tensor
        .detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous();
    let numel = cpu.numel();
    let mut data = vec![0u8; numel * 4];
    cpu.copy_data_u8(&mut data, numel);
    Blob {
        shape: cpu.size().iter().map(|&d| d as usize).collect(),
        data,
    }
}

fn crc_of<'a>(datas: impl Iterator<Item = &'a [u8]>) -> String {
    let mut hasher = crc32fast::Hasher::new();
    for data in datas {
        hasher.update(data);
    }
    format!("{:08x}", hasher.finalize())
}

/// Serialises `tensors` with `metadata` (plus format, agent and checksum) to bytes.
pub fn encode(
    format: &str,
    agent: &str,
    tensors: &[(String, Tensor)],
    metadata: BTreeMap<String, String>,
) -> Vec<u8> {
    let mut blobs: BTreeMap<&str, Blob> = BTreeMap::new();
    for (name, tensor) in tensors {
        blobs.insert(name.as_str(), blob(tensor));
    }
    let mut info: HashMap<String, String> = metadata.into_iter().collect();
    info.insert(KEY_FORMAT.into(), format.into());
    info.insert(KEY_AGENT.into(), agent.into());
    info.insert(
        KEY_CRC.into(),
        crc_of(blobs.values().map(|b| b.data.as_slice())),
    );
    safetensors::tensor::serialize(blobs.iter().map(|(n, b)| (*n, b)), &Some(info))
        .expect("f32 tensors with consistent sizes always serialise")
}

/// Writes bytes to `path` atomically (temporary file, fsync, rename).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |action, source| CheckpointError::Io {
        action,
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let mut file = std::fs::File::create(&tmp).map_err(|e| io("create", e))?;
    file.write_all(bytes).map_err(|e| io("write", e))?;
    file.sync_all().map_err(|e| io("sync", e))?;
    std::fs::rename(&tmp, path).map_err(|e| io("rename into", e))
}

pub fn read_file(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    std::fs::read(path).map_err(|source| CheckpointError::Io {
        action: "read",
        path: path.to_path_buf(),
        source,
    })
}

/// Largest header `read_header_metadata` reads (safetensors' own limit).
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// The string metadata of a safetensors file, from its header alone: the 8-byte length, the
/// JSON header (at most [`MAX_HEADER_BYTES`]), and a check that the tensors' data offsets end
/// exactly at the file's end. The tensor data is never read.
pub fn read_header_metadata(path: &Path) -> Result<HashMap<String, String>, CheckpointError> {
    use std::io::Read;
    let io = |source| CheckpointError::Io {
        action: "read",
        path: path.to_path_buf(),
        source,
    };
    let corrupt = |reason: String| CheckpointError::Corrupt {
        what: path.display().to_string(),
        reason,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len();
    let mut len = [0u8; 8];
    file.read_exact(&mut len)
        .map_err(|_| corrupt(format!("{file_len} bytes, shorter than a header")))?;
    let n = u64::from_le_bytes(len);
    if n > MAX_HEADER_BYTES || n + 8 > file_len {
        return Err(corrupt(format!(
            "header length {n} does not fit a {file_len}-byte file"
        )));
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).map_err(io)?;
    let meta: safetensors::tensor::Metadata = serde_json::from_slice(&header)
        .map_err(|e| corrupt(format!("header is not safetensors JSON: {e}")))?;
    let data_end = meta
        .tensors()
        .values()
        .map(|info| info.data_offsets.1 as u64)
        .max()
        .unwrap_or(0);
    if 8 + n + data_end != file_len {
        return Err(corrupt(format!(
            "the header's tensors end at byte {}, the file at {file_len}",
            8 + n + data_end
        )));
    }
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// What an agent hands the one checkpoint path of both agents (`save`, `load`, `params`,
/// `load_params` below): its tensors, its counters as metadata, and how to take them back.
pub trait Checkpointed {
    /// The agent kind written into every checkpoint and blob (`AgentKind::name`).
    fn kind_name(&self) -> &'static str;
    /// Every tensor a checkpoint holds, in a fixed order.
    fn checkpoint_tensors(&self) -> Vec<(String, Tensor)>;
    /// The tensors acting needs (the parameter blob actors load).
    fn acting_tensors(&self) -> Vec<(String, Tensor)>;
    /// Counters, seed, acting-RNG position and config, as strings.
    fn metadata(&self) -> BTreeMap<String, String>;
    /// The learner step the parameter blob is tagged with.
    fn learner_step(&self) -> u64;
    /// Checks everything in `decoded` first, then copies it in; on an error nothing changed.
    fn restore(&mut self, decoded: &Decoded) -> Result<(), AgentError>;
}

/// Writes `agent`'s full checkpoint to `path` (atomically).
pub fn save(agent: &impl Checkpointed, path: &Path) -> Result<(), AgentError> {
    let bytes = encode(
        CHECKPOINT_FORMAT,
        agent.kind_name(),
        &agent.checkpoint_tensors(),
        agent.metadata(),
    );
    Ok(write_file(path, &bytes)?)
}

/// Loads the checkpoint at `path` into `agent`, or leaves it unchanged with the error.
pub fn load(agent: &mut impl Checkpointed, path: &Path) -> Result<(), AgentError> {
    let bytes = read_file(path)?;
    let decoded = decode(
        &path.display().to_string(),
        &bytes,
        CHECKPOINT_FORMAT,
        agent.kind_name(),
    )?;
    agent.restore(&decoded)
}

/// The acting weights of `agent` as a parameter blob tagged with its step.
pub fn params(agent: &impl Checkpointed) -> Vec<u8> {
    let meta = BTreeMap::from([("step".to_string(), agent.learner_step().to_string())]);
    encode(
        PARAMS_FORMAT,
        agent.kind_name(),
        &agent.acting_tensors(),
        meta,
    )
}

/// Copies a parameter blob's acting weights into `agent` (all checked before any is copied).
pub fn load_params(agent: &impl Checkpointed, blob: &[u8]) -> Result<(), AgentError> {
    let decoded = decode("parameter blob", blob, PARAMS_FORMAT, agent.kind_name())?;
    let tensors = agent.acting_tensors();
    decoded.check(&tensors)?;
    decoded.copy_into(&tensors);
    Ok(())
}

/// A parsed and checksum-verified checkpoint or blob.
pub struct Decoded<'a> {
    what: String,
    tensors: SafeTensors<'a>,
    metadata: HashMap<String, String>,
}

/// Parses `bytes`, checks the format tag, the agent kind and the checksum.
pub fn decode<'a>(
    what: &str,
    bytes: &'a [u8],
    format: &'static str,
    agent: &str,
) -> Result<Decoded<'a>, CheckpointError> {
    let corrupt = |reason: String| CheckpointError::Corrupt {
        what: what.to_string(),
        reason,
    };
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| corrupt(format!("{e:?}")))?;
    let metadata = header.metadata().clone().unwrap_or_default();
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| corrupt(format!("{e:?}")))?;
    let found = metadata
        .get(KEY_FORMAT)
        .cloned()
        .unwrap_or_else(|| "none".into());
    if found != format {
        return Err(CheckpointError::WrongFormat {
            what: what.to_string(),
            expected: format,
            found,
        });
    }
    let found_agent = metadata.get(KEY_AGENT).cloned().unwrap_or_default();
    if found_agent != agent {
        return Err(CheckpointError::AgentKind {
            what: what.to_string(),
            expected: agent.to_string(),
            found: found_agent,
        });
    }
    let mut names: Vec<String> = tensors.names().into_iter().cloned().collect();
    names.sort();
    let views: Vec<_> = names
        .iter()
        .map(|n| tensors.tensor(n).map_err(|e| corrupt(format!("{e:?}"))))
        .collect::<Result<_, _>>()?;
    if views.iter().any(|v| v.dtype() != Dtype::F32) {
        return Err(corrupt("a tensor is not f32".into()));
    }
    let crc = crc_of(views.iter().map(|v| v.data()));
    if metadata.get(KEY_CRC) != Some(&crc) {
        return Err(corrupt(format!(
            "tensor data checksum {crc} does not match the stored {}",
            metadata.get(KEY_CRC).map_or("(none)", String::as_str)
        )));
    }
    Ok(Decoded {
        what: what.to_string(),
        tensors,
        metadata,
    })
}

impl Decoded<'_> {
    /// Checks that the stored tensors are exactly `targets` by name and shape; the first
    /// mismatch (in `targets` order) is the error.
    pub fn check(&self, targets: &[(String, Tensor)]) -> Result<(), CheckpointError> {
        for (name, target) in targets {
            let view = self
                .tensors
                .tensor(name)
                .map_err(|_| CheckpointError::MissingTensor {
                    what: self.what.clone(),
                    tensor: name.clone(),
                })?;
            let found: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
            if found != target.size() {
                return Err(CheckpointError::Shape {
                    what: self.what.clone(),
                    tensor: name.clone(),
                    expected: target.size(),
                    found,
                });
            }
        }
        if self.tensors.len() != targets.len() {
            let known: std::collections::HashSet<&str> =
                targets.iter().map(|(n, _)| n.as_str()).collect();
            let mut extra: Vec<&String> = self
                .tensors
                .names()
                .into_iter()
                .filter(|n| !known.contains(n.as_str()))
                .collect();
            extra.sort();
            return Err(CheckpointError::UnexpectedTensor {
                what: self.what.clone(),
                tensor: extra.first().map_or_else(String::new, |n| n.to_string()),
            });
        }
        Ok(())
    }

    /// Copies the stored values into `targets` (call `check` first).
    pub fn copy_into(&self, targets: &[(String, Tensor)]) {
        let _guard = tch::no_grad_guard();
        for (name, target) in targets {
            let view = self.tensors.tensor(name).expect("checked");
            let source = Tensor::f_from_data_size(view.data(), &target.size(), Kind::Float)
                .expect("checked shape");
            target.shallow_clone().copy_(&source);
        }
    }

    /// A stored string.
    pub fn text(&self, key: &'static str) -> Result<&str, CheckpointError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| CheckpointError::Metadata {
                what: self.what.clone(),
                key,
            })
    }

    /// A stored integer counter.
    pub fn number<T: std::str::FromStr>(&self, key: &'static str) -> Result<T, CheckpointError> {
        self.text(key)?
            .parse()
            .map_err(|_| CheckpointError::Metadata {
                what: self.what.clone(),
                key,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensors() -> Vec<(String, Tensor)> {
        vec![
            (
                "a/w".to_string(),
                Tensor::from_slice(&[1.0f32, 2.0, 3.0, 4.0]).view([2, 2]),
            ),
            ("b".to_string(), Tensor::from_slice(&[5.0f32])),
        ]
    }

    #[test]
    fn round_trip_restores_values_and_metadata() {
        let mut meta = BTreeMap::new();
        meta.insert("step".to_string(), "12".to_string());
        let bytes = encode(PARAMS_FORMAT, "dreamerv3", &tensors(), meta);
        let decoded = decode("blob", &bytes, PARAMS_FORMAT, "dreamerv3").unwrap();
        let targets: Vec<(String, Tensor)> = tensors()
            .iter()
            .map(|(n, t)| (n.clone(), t.zeros_like()))
            .collect();
        decoded.check(&targets).unwrap();
        decoded.copy_into(&targets);
        assert!(targets[0].1.equal(&tensors()[0].1));
        assert_eq!(decoded.number::<u64>("step").unwrap(), 12);
    }

    #[test]
    fn the_header_alone_gives_the_metadata_and_its_offsets_must_end_at_the_files_end() {
        let dir = std::env::temp_dir().join(format!("hrl-header-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let meta = BTreeMap::from([("step".to_string(), "7".to_string())]);
        let bytes = encode(PARAMS_FORMAT, "dreamerv3", &tensors(), meta);
        let path = dir.join("ok.ckpt");
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read_header_metadata(&path).unwrap()["step"], "7");

        // Truncated data, extra bytes, a header length past the end, and no header at all.
        for (name, data) in [
            ("short", &bytes[..bytes.len() - 1]),
            ("long", &[bytes.as_slice(), b"x"].concat()[..]),
            (
                "huge-header",
                &[u64::MAX.to_le_bytes().as_slice(), b"{}"].concat()[..],
            ),
            ("tiny", &b"abc"[..]),
        ] {
            let path = dir.join(name);
            std::fs::write(&path, data).unwrap();
            let err = read_header_metadata(&path).unwrap_err();
            assert!(
                matches!(err, CheckpointError::Corrupt { .. }),
                "{name}: {err}"
            );
        }

        // A 64 GiB file (sparse: no disk used) whose header says so: read from the header
        // alone. Reading the whole file would need 64 GiB of memory.
        let n_floats: usize = 16 << 30;
        let header = format!(
            "{{\"__metadata__\":{{\"step\":\"9\"}},\"w\":{{\"dtype\":\"F32\",\"shape\":[{n_floats}],\"data_offsets\":[0,{}]}}}}",
            n_floats * 4
        );
        let path = dir.join("big.ckpt");
        let mut file = std::fs::File::create(&path).unwrap();
        file.write_all(&(header.len() as u64).to_le_bytes())
            .unwrap();
        file.write_all(header.as_bytes()).unwrap();
        file.set_len(8 + header.len() as u64 + n_floats as u64 * 4)
            .unwrap();
        drop(file);
        assert_eq!(read_header_metadata(&path).unwrap()["step"], "9");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn flipped_data_byte_fails_the_checksum() {
        let mut bytes = encode(PARAMS_FORMAT, "dreamerv3", &tensors(), BTreeMap::new());
        let last = bytes.len() - 1;
        bytes[last] ^= 0x40;
        let err = decode("blob", &bytes, PARAMS_FORMAT, "dreamerv3")
            .err()
            .unwrap();
        assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");
    }

    #[test]
    fn truncated_bytes_are_corrupt() {
        let bytes = encode(PARAMS_FORMAT, "dreamerv3", &tensors(), BTreeMap::new());
        for len in [0, 5, bytes.len() / 2, bytes.len() - 1] {
            let err = decode("blob", &bytes[..len], PARAMS_FORMAT, "dreamerv3")
                .err()
                .unwrap();
            assert!(
                matches!(err, CheckpointError::Corrupt { .. }),
                "{len}: {err}"
            );
        }
    }

    #[test]
    fn shape_mismatch_names_the_first_tensor_and_both_shapes() {
        let bytes = encode(PARAMS_FORMAT, "dreamerv3", &tensors(), BTreeMap::new());
        let decoded = decode("blob", &bytes, PARAMS_FORMAT, "dreamerv3").unwrap();
        let targets = vec![
            (
                "a/w".to_string(),
                Tensor::zeros([4, 1], (Kind::Float, Device::Cpu)),
            ),
            (
                "b".to_string(),
                Tensor::zeros([3], (Kind::Float, Device::Cpu)),
            ),
        ];
        let err = decoded.check(&targets).unwrap_err();
        assert_eq!(
            err.to_string(),
            "'blob': tensor 'a/w' has shape [2, 2] there but [4, 1] in this agent (another preset or config?)"
        );
    }

    #[test]
    fn other_agent_kind_and_other_format_are_named() {
        let bytes = encode(PARAMS_FORMAT, "director", &tensors(), BTreeMap::new());
        let err = decode("blob", &bytes, PARAMS_FORMAT, "dreamerv3")
            .err()
            .unwrap();
        assert_eq!(
            err.to_string(),
            "'blob' holds a 'director' agent; this agent is 'dreamerv3'"
        );
        let err = decode("blob", &bytes, CHECKPOINT_FORMAT, "director")
            .err()
            .unwrap();
        assert!(matches!(err, CheckpointError::WrongFormat { .. }));
    }
}
