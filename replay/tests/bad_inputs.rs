//! Issue 15 item 7, bad inputs: a live replay with credentials on is sent every kind of bad
//! input its data plane can get (forged and misused credentials, damaged, truncated and
//! random chunk bytes, chunks that lie about their sizes or values, forged actor ids and
//! sequence numbers, unknown tables, impossible batches, malformed protobuf, oversized
//! messages, bytes that are not HTTP/2 at all). Each must be answered with a clear error: the
//! status code or acknowledgement the case names, with a message that says what is wrong.
//! And each must change nothing replay stores: the tables' chunks, steps, episodes and log,
//! the log directory's files byte for byte, and the actor ids it has handed out.
//!
//! The suite prints its table (case, expected, got) and asserts that at least 25 kinds were
//! tried and every one refused; the README's fault-suite table quotes the count.

mod common;

use std::collections::BTreeMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::Path;

use common::*;
use hrl_proto::credential::{Credential, JobKey, Role};
use hrl_proto::v1 as pb;
use hrl_replay::envelope::Envelope;
use hrl_replay::{Chunk, LAYOUT_VERSION, MAGIC};
use tonic::Code;

/// What a case must get back.
#[derive(Debug)]
enum Expect {
    /// The call fails with this status code and a message containing the text.
    Status(Code, &'static str),
    /// Insert acknowledges the chunk as REJECTED, its error containing the text.
    Rejected(&'static str),
    /// Not gRPC: the connection is closed on the sender; replay keeps serving others.
    Closed,
}

/// What came back.
#[derive(Debug)]
enum Got {
    Status(Code, String),
    Ack(pb::InsertAck),
    /// The call succeeded (a bad input accepted: always a failure of the case).
    Accepted(String),
    Closed(String),
}

impl Expect {
    fn holds(&self, got: &Got) -> bool {
        let says =
            |message: &str, text: &str| message.to_lowercase().contains(&text.to_lowercase());
        match (self, got) {
            (Expect::Status(code, text), Got::Status(got, message)) => {
                code == got && says(message, text)
            }
            (Expect::Rejected(text), Got::Ack(ack)) => {
                ack.outcome == pb::insert_ack::Outcome::Rejected as i32 && says(&ack.error, text)
            }
            (Expect::Closed, Got::Closed(_)) => true,
            _ => false,
        }
    }
}

/// Everything replay stores, read back: per table (chunks, steps, episodes, inserted chunks,
/// duplicates, log records, log bytes, segments), the log directory's files with their bytes,
/// and the next actor id Register would hand out is covered by the `actor_ids` file's bytes.
#[derive(Debug, PartialEq)]
struct Stored {
    tables: Vec<[u64; 8]>,
    files: BTreeMap<String, Vec<u8>>,
}

async fn stored(address: SocketAddr, credential: &Credential, dir: &Path) -> Stored {
    let stats = grpc_client(address)
        .await
        .stats(credential.request(pb::StatsRequest {}))
        .await
        .unwrap()
        .into_inner();
    let tables = stats
        .tables
        .iter()
        .map(|t| {
            [
                t.chunks,
                t.steps,
                t.episodes,
                t.inserted_chunks,
                t.duplicates,
                t.log_records,
                t.log_bytes,
                t.log_segments,
            ]
        })
        .collect();
    let mut files = BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(at) = pending.pop() {
        for entry in std::fs::read_dir(&at).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                pending.push(path);
            } else {
                let name = path.strip_prefix(dir).unwrap().display().to_string();
                files.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    Stored { tables, files }
}

async fn insert(address: SocketAddr, credential: &Credential, table: &str, chunk: Vec<u8>) -> Got {
    let request = pb::InsertRequest {
        table: table.into(),
        chunk,
    };
    let response = grpc_client(address)
        .await
        .insert(credential.request(tokio_stream::iter(vec![request])))
        .await;
    match response {
        Err(status) => Got::Status(status.code(), status.message().into()),
        Ok(response) => match response.into_inner().message().await {
            Err(status) => Got::Status(status.code(), status.message().into()),
            Ok(Some(ack)) if ack.outcome == pb::insert_ack::Outcome::Stored as i32 => {
                Got::Accepted(format!("{ack:?}"))
            }
            Ok(Some(ack)) => Got::Ack(ack),
            Ok(None) => Got::Closed("the stream ended without an acknowledgement".into()),
        },
    }
}

fn status<T: std::fmt::Debug>(result: Result<tonic::Response<T>, tonic::Status>) -> Got {
    match result {
        Ok(response) => Got::Accepted(format!("{:?}", response.into_inner())),
        Err(status) => Got::Status(status.code(), status.message().into()),
    }
}

async fn sample(address: SocketAddr, credential: &Credential, request: pb::SampleRequest) -> Got {
    let response = grpc_client(address)
        .await
        .sample(credential.request(request))
        .await;
    match response {
        Err(status) => Got::Status(status.code(), status.message().into()),
        Ok(response) => match response.into_inner().message().await {
            Err(status) => Got::Status(status.code(), status.message().into()),
            Ok(batch) => Got::Accepted(format!("a batch: {}", batch.is_some())),
        },
    }
}

/// The chunk envelope, to re-seal bytes after a field is rewritten (so the case reaches the
/// check it is about rather than stopping at the CRC).
const CHUNK_ENVELOPE: Envelope = Envelope {
    magic: MAGIC,
    version: LAYOUT_VERSION,
    header_bytes: hrl_replay::chunk::FIXED_HEADER_BYTES,
};

/// `chunk`'s bytes with `edit` applied, re-sealed.
fn resealed(chunk: &Chunk, edit: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut bytes = chunk.encode();
    edit(&mut bytes);
    CHUNK_ENVELOPE.seal(&mut bytes);
    bytes
}

fn put_u32(bytes: &mut [u8], at: usize, value: u32) {
    bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
}

/// Stand-ins for replay's request messages with a field of the wrong type: the bytes are a
/// well-formed gRPC frame but not a valid protobuf of the method's request.
#[derive(Clone, PartialEq, prost::Message)]
struct NotUtf8Table {
    /// `InsertRequest.table` / `SampleRequest.table` is a string; these bytes are not UTF-8.
    #[prost(bytes = "vec", tag = "1")]
    table: Vec<u8>,
}

/// Calls `path` with `message` encoded as it is, whatever the method expects.
async fn raw_unary<M: prost::Message + Default + 'static>(
    address: SocketAddr,
    credential: &Credential,
    path: &'static str,
    message: M,
) -> Got {
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{address}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    let codec = tonic_prost::ProstCodec::<M, pb::LastSequenceResponse>::default();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(path);
    match grpc.unary(credential.request(message), path, codec).await {
        Ok(_) => Got::Accepted("an answer".into()),
        Err(status) => Got::Status(status.code(), status.message().into()),
    }
}

/// Writes `bytes` to replay's gRPC port over plain TCP and reads until the server closes.
fn raw_tcp(address: SocketAddr, bytes: &[u8]) -> Got {
    use std::io::Read;
    let mut socket = std::net::TcpStream::connect(address).unwrap();
    socket
        .set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    let _ = socket.write_all(bytes);
    let mut answer = Vec::new();
    match socket.read_to_end(&mut answer) {
        Ok(_) => Got::Closed(format!("closed after {} bytes of answer", answer.len())),
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => {
            Got::Closed("connection reset".into())
        }
        Err(e) => Got::Accepted(format!("the connection stayed open: {e}")),
    }
}

#[test]
fn every_kind_of_bad_input_is_refused_clearly_and_changes_nothing_stored() {
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let key = JobKey::generate();
    let mut config = config(dir.path(), "bad_inputs", free_table());
    config.server.authenticate = true;
    config.server.job_key = Some(key.clone());
    config.server.max_message_bytes = 1 << 20;
    let server = start(&runtime, config);
    let address = server.grpc_address();
    let log_dir = dir.path().to_path_buf();

    let rows = runtime.block_on(async {
        let actor5 = Credential::token(&key.actor_token(5));
        let shared = Credential::token(&key.token(Role::Actor));
        let learner = Credential::token(&key.token(Role::Learner));
        // Something stored first, so that "nothing changed" is about real state: actor 5's
        // chunks 0..4, and an actor id handed out by Register.
        for sequence in 0..4 {
            let got = insert(address, &actor5, "train", chunk(5, sequence).encode()).await;
            assert!(matches!(got, Got::Accepted(_)), "{got:?}");
        }
        grpc_client(address)
            .await
            .register(shared.request(pb::RegisterRequest {}))
            .await
            .unwrap();
        let before = stored(address, &actor5, &log_dir).await;
        assert_eq!(before.tables[0][0], 4, "{before:?}");

        let next = chunk(5, 4);
        let rewritten_id =
            Credential::token(&key.actor_token(5).replacen("actor-5.", "actor-6.", 1));
        let mut random = vec![0u8; 4096];
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for byte in &mut random {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            *byte = state as u8;
        }
        let good = next.encode();
        let mut flipped = good.clone();
        let middle = flipped.len() / 2;
        flipped[middle] ^= 0x40;
        let mut nan = next.clone();
        nan.reward[3] = f32::NAN;
        let mut wide = next.clone();
        wide.action[1] = 2.0;
        let mut flag = next.clone();
        flag.is_last[2] = 7;
        let mut shaped = chunk_shaped(5, 4, STEPS, PROPRIO + 1, ACTION);
        shaped.sequence = 4;
        let huge_steps = chunk_shaped(5, 4, 100, PROPRIO, ACTION).encode(); // > 1 MiB message

        use Code::*;
        use Expect::*;
        let mut cases: Vec<(&str, Expect, Got)> = Vec::new();
        // Credentials (Insert, which stores, is the method a forger wants).
        cases.push((
            "Insert with no credential",
            Status(Unauthenticated, "missing"),
            insert(address, &Credential::none(), "train", good.clone()).await,
        ));
        cases.push((
            "Insert with another job's token",
            Status(Unauthenticated, "not made for this job"),
            insert(
                address,
                &Credential::token(&JobKey::generate().actor_token(5)),
                "train",
                good.clone(),
            )
            .await,
        ));
        cases.push((
            "Insert with a bearer value that is not a token",
            Status(Unauthenticated, "not an hrl job token"),
            insert(
                address,
                &Credential::token("let me in"),
                "train",
                good.clone(),
            )
            .await,
        ));
        cases.push((
            "Insert with a bound token whose actor id was rewritten",
            Status(Unauthenticated, "token"),
            insert(address, &rewritten_id, "train", good.clone()).await,
        ));
        cases.push((
            "Insert with the learner's token",
            Status(PermissionDenied, "may not call this"),
            insert(address, &learner, "train", good.clone()).await,
        ));
        cases.push((
            "Insert with the job's shared actor token",
            Status(PermissionDenied, "Register"),
            insert(address, &shared, "train", good.clone()).await,
        ));
        cases.push((
            "Sample with an actor's token",
            Status(PermissionDenied, "may not call this"),
            sample(
                address,
                &actor5,
                pb::SampleRequest {
                    table: "train".into(),
                    batch_size: 0,
                    seq_len: 0,
                    max_batches: 1,
                },
            )
            .await,
        ));
        cases.push((
            "LastSequence for another actor's id",
            Status(PermissionDenied, "actor"),
            status(
                grpc_client(address)
                    .await
                    .last_sequence(actor5.request(pb::LastSequenceRequest {
                        actor_id: 6,
                        table: "train".into(),
                    }))
                    .await,
            ),
        ));
        cases.push((
            "Register with the learner's token",
            Status(PermissionDenied, "may not call this"),
            status(
                grpc_client(address)
                    .await
                    .register(learner.request(pb::RegisterRequest {}))
                    .await,
            ),
        ));
        // Chunk bytes.
        cases.push((
            "a chunk of random bytes",
            Rejected("magic"),
            insert(address, &actor5, "train", random.clone()).await,
        ));
        cases.push((
            "an empty chunk",
            Rejected("truncated"),
            insert(address, &actor5, "train", Vec::new()).await,
        ));
        cases.push((
            "a chunk cut in half",
            Rejected("truncated: expected"),
            insert(address, &actor5, "train", good[..good.len() / 2].to_vec()).await,
        ));
        cases.push((
            "a chunk cut inside its header",
            Rejected("truncated"),
            insert(address, &actor5, "train", good[..40].to_vec()).await,
        ));
        cases.push((
            "a chunk with one bit flipped",
            Rejected("CRC32C"),
            insert(address, &actor5, "train", flipped).await,
        ));
        cases.push((
            "a chunk of another layout version",
            Rejected("version"),
            insert(
                address,
                &actor5,
                "train",
                resealed(&next, |b| put_u32(b, 8, LAYOUT_VERSION + 1)),
            )
            .await,
        ));
        cases.push((
            "a chunk whose header claims more steps than its bytes",
            Rejected("total_len"),
            insert(
                address,
                &actor5,
                "train",
                resealed(&next, |b| put_u32(b, 52, STEPS as u32 * 2)),
            )
            .await,
        ));
        cases.push((
            "a chunk of zero steps",
            Rejected("steps is 0"),
            insert(
                address,
                &actor5,
                "train",
                resealed(&next, |b| put_u32(b, 52, 0)),
            )
            .await,
        ));
        cases.push((
            "a chunk with another image shape",
            Rejected("image shape"),
            insert(
                address,
                &actor5,
                "train",
                resealed(&next, |b| put_u32(b, 56, 32)),
            )
            .await,
        ));
        cases.push((
            "a chunk whose task section is garbage",
            Rejected("task"),
            insert(
                address,
                &actor5,
                "train",
                resealed(&next, |b| {
                    let start = hrl_replay::chunk::FIXED_HEADER_BYTES;
                    for byte in &mut b[start..start + 8] {
                        *byte = 0xff;
                    }
                }),
            )
            .await,
        ));
        cases.push((
            "a chunk with a NaN reward",
            Rejected("finite"),
            insert(address, &actor5, "train", nan.encode()).await,
        ));
        cases.push((
            "a chunk with an action outside [-1, 1]",
            Rejected("action"),
            insert(address, &actor5, "train", wide.encode()).await,
        ));
        cases.push((
            "a chunk with a flag that is neither 0 nor 1",
            Rejected("is_last"),
            insert(address, &actor5, "train", flag.encode()).await,
        ));
        cases.push((
            "a chunk with another proprio size than the table's",
            Rejected("proprio"),
            insert(address, &actor5, "train", shaped.encode()).await,
        ));
        // Identity and sequence numbers.
        cases.push((
            "a chunk under another actor's id",
            Rejected("credential"),
            insert(address, &actor5, "train", chunk(6, 0).encode()).await,
        ));
        cases.push((
            "a chunk numbered u64::MAX",
            Rejected("jumps"),
            insert(address, &actor5, "train", chunk(5, u64::MAX).encode()).await,
        ));
        cases.push((
            "a chunk numbered far past the actor's last",
            Rejected("jumps"),
            insert(address, &actor5, "train", chunk(5, 4 + 5000).encode()).await,
        ));
        cases.push((
            "a chunk for a table replay does not have",
            Rejected("unknown table"),
            insert(address, &actor5, "nosuch", good.clone()).await,
        ));
        // Sampling.
        cases.push((
            "Sample of a table replay does not have",
            Status(NotFound, "nosuch"),
            sample(
                address,
                &learner,
                pb::SampleRequest {
                    table: "nosuch".into(),
                    batch_size: 0,
                    seq_len: 0,
                    max_batches: 1,
                },
            )
            .await,
        ));
        cases.push((
            "Sample of a batch larger than a message may carry",
            Status(InvalidArgument, "max_message_bytes"),
            sample(
                address,
                &learner,
                pb::SampleRequest {
                    table: "train".into(),
                    batch_size: 64,
                    seq_len: 64,
                    max_batches: 1,
                },
            )
            .await,
        ));
        cases.push((
            "LastSequence of a table replay does not have",
            Status(NotFound, "nosuch"),
            status(
                grpc_client(address)
                    .await
                    .last_sequence(actor5.request(pb::LastSequenceRequest {
                        actor_id: 5,
                        table: "nosuch".into(),
                    }))
                    .await,
            ),
        ));
        // Frames that are not the method's message, or not gRPC at all.
        cases.push((
            "Insert message larger than max_message_bytes",
            Status(OutOfRange, "message"),
            insert(address, &actor5, "train", huge_steps).await,
        ));
        cases.push((
            "LastSequence request that is not valid protobuf",
            Status(Internal, "decode"),
            raw_unary(
                address,
                &actor5,
                "/hrl.v1.Replay/LastSequence",
                NotUtf8Table {
                    table: vec![0xff, 0xfe, 0x80],
                },
            )
            .await,
        ));
        cases.push((
            "random bytes to the gRPC port",
            Closed,
            raw_tcp(address, &random),
        ));
        cases.push((
            "an HTTP/2 preface and then garbage",
            Closed,
            raw_tcp(
                address,
                &[
                    b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n".as_slice(),
                    &random[..64],
                ]
                .concat(),
            ),
        ));

        let after = stored(address, &actor5, &log_dir).await;
        assert_eq!(after, before, "a bad input changed what replay stores");
        // Replay still serves: the actor's next good chunk is stored.
        let got = insert(address, &actor5, "train", good).await;
        assert!(matches!(got, Got::Accepted(_)), "{got:?}");
        cases
    });
    stop(&runtime, server);

    let mut table = String::from("| bad input | expected | got | refused |\n|---|---|---|---|\n");
    let mut failed = Vec::new();
    for (name, expect, got) in &rows {
        let ok = expect.holds(got);
        if !ok {
            failed.push(format!("{name}: expected {expect:?}, got {got:?}"));
        }
        let got_text = match got {
            Got::Status(code, message) => format!("{code:?}: {message}"),
            Got::Ack(ack) => format!("REJECTED: {}", ack.error),
            Got::Accepted(what) => format!("ACCEPTED {what}"),
            Got::Closed(what) => format!("closed ({what})"),
        };
        let got_text: String = got_text.chars().take(110).collect();
        table.push_str(&format!(
            "| {name} | {expect:?} | {} | {} |\n",
            got_text.replace('|', "/"),
            if ok { "yes" } else { "NO" }
        ));
    }
    println!("{table}");
    println!(
        "{} kinds of bad input tried, {} refused as expected",
        rows.len(),
        rows.len() - failed.len()
    );
    assert!(failed.is_empty(), "{}", failed.join("\n"));
    assert!(
        rows.len() >= 25,
        "issue 15 asks for at least 25 kinds; {} tried",
        rows.len()
    );
}

/// The client side of the oversized message above: the gRPC sink refuses, by name, a chunk
/// that cannot fit in one message, instead of buffering it and failing its stream on every
/// re-send, forever; nothing is buffered or sent.
#[test]
fn the_grpc_sink_refuses_a_chunk_larger_than_a_message_and_buffers_nothing() {
    use hrl_replay::{ChunkSink, GrpcChunkSink, SinkError, SinkOptions};
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let server = start(
        &runtime,
        config(dir.path(), "bad_inputs_sink", free_table()),
    );
    let options = SinkOptions {
        max_message_bytes: 1 << 20,
        ..SinkOptions::default()
    };
    let mut sink = GrpcChunkSink::connect(&server.grpc_address().to_string(), options).unwrap();
    let huge = chunk_shaped(5, 0, 100, PROPRIO, ACTION).encode();
    match sink.send("train", huge.clone()) {
        Err(SinkError::TooLarge { len, max }) => {
            assert_eq!((len, max), (huge.len(), 1 << 20));
        }
        other => panic!("expected TooLarge, got {other:?}"),
    }
    let message = SinkError::TooLarge {
        len: huge.len(),
        max: 1 << 20,
    }
    .to_string();
    assert!(message.contains("chunk_steps"), "{message}");
    assert_eq!((sink.stats().sent, sink.stats().unacked), (0, 0));
    // A chunk that fits still goes through.
    sink.send("train", chunk(5, 0).encode()).unwrap();
    sink.flush(std::time::Duration::from_secs(30)).unwrap();
    assert_eq!(sink.stats().stored, 1);
    drop(sink);
    stop(&runtime, server);
}

/// A replay whose message limit is below the sink's: the chunk it cannot read is answered
/// OUT_OF_RANGE (after the acks of the chunks before it). The sink takes that as replay's
/// final answer for that chunk, a rejection the actor reports, and goes on with the chunks
/// after it. Before, it re-sent the chunk on a new stream forever, and nothing after it was
/// ever stored.
#[test]
fn a_chunk_over_replays_message_limit_is_rejected_once_and_the_next_ones_are_stored() {
    use hrl_replay::{ChunkSink, GrpcChunkSink, SinkOptions};
    let dir = tempfile::tempdir().unwrap();
    let runtime = runtime();
    let mut config = config(dir.path(), "bad_inputs_limit", free_table());
    config.server.max_message_bytes = 1 << 20;
    let server = start(&runtime, config);
    let address = server.grpc_address().to_string();
    let options = SinkOptions {
        max_message_bytes: 4 << 20,
        ..SinkOptions::default()
    };
    let mut sink = GrpcChunkSink::connect(&address, options).unwrap();
    let big = chunk_shaped(5, 1, 100, PROPRIO, ACTION).encode();
    assert!(big.len() > 1 << 20 && big.len() < 4 << 20, "{}", big.len());
    sink.send("train", chunk(5, 0).encode()).unwrap();
    sink.send("train", big).unwrap();
    sink.send("train", chunk(5, 2).encode()).unwrap();
    sink.flush(std::time::Duration::from_secs(30)).unwrap();
    let rejections = sink.take_rejections();
    assert_eq!(rejections.len(), 1, "{rejections:?}");
    assert_eq!(rejections[0].sequence, 1, "{rejections:?}");
    assert!(
        rejections[0].reason.contains("message limit"),
        "{rejections:?}"
    );
    let stats = sink.stats();
    assert_eq!(
        (stats.stored, stats.rejected, stats.unacked),
        (2, 1, 0),
        "{stats:?}"
    );
    drop(sink);
    let held = runtime.block_on(async {
        let mut client =
            hrl_proto::v1::replay_client::ReplayClient::connect(format!("http://{address}"))
                .await
                .unwrap();
        client
            .stats(hrl_proto::v1::StatsRequest {})
            .await
            .unwrap()
            .into_inner()
    });
    assert_eq!(held.tables[0].chunks, 2, "{held:?}");
    stop(&runtime, server);
}
