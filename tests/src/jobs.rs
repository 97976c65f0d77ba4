//! The orchestrator's JobService as a test drives it: a client with the bearer token, a real
//! `hrl-orchestrator` with a small data-plane shape, and waits on a job's state.

use std::time::Duration;

use hrl_proto::v1 as pb;
use pb::job_service_client::JobServiceClient;
use tonic::transport::Channel;
use tonic::{Request, Status};

use crate::{write_config, Proc};

/// The token the orchestrators of [`start_orchestrator`] check.
pub const TOKEN: &str = "e2e-token";
/// The longest a wait on a job's state may take.
pub const LONG: Duration = Duration::from_secs(400);

/// Adds `authorization: Bearer <token>` to every call.
#[derive(Clone)]
pub struct Bearer(tonic::metadata::MetadataValue<tonic::metadata::Ascii>);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        request
            .metadata_mut()
            .insert("authorization", self.0.clone());
        Ok(request)
    }
}

pub type Jobs = JobServiceClient<tonic::service::interceptor::InterceptedService<Channel, Bearer>>;

pub fn client(channel: &Channel, token: &str) -> Jobs {
    let value = format!("Bearer {token}").parse().unwrap();
    JobServiceClient::with_interceptor(channel.clone(), Bearer(value))
}

pub fn train(task: &str, steps: i64) -> pb::SubmitJobRequest {
    pb::SubmitJobRequest {
        spec: Some(pb::JobSpec {
            kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                agent: "dreamerv3".into(),
                task: task.into(),
                preset: "tiny".into(),
                overrides: Vec::new(),
                steps,
                actors: 1,
                seed: 3,
                layout: None,
            })),
        }),
    }
}

pub fn state(job: &pb::Job) -> pb::JobState {
    pb::JobState::try_from(job.state).unwrap()
}

pub async fn get(jobs: &mut Jobs, id: &str) -> pb::Job {
    jobs.get_job(pb::GetJobRequest { job_id: id.into() })
        .await
        .unwrap()
        .into_inner()
}

/// Polls GetJob every 200 ms until `condition` holds (panics after `limit`).
pub async fn until(
    jobs: &mut Jobs,
    id: &str,
    what: &str,
    mut condition: impl FnMut(&pb::Job) -> bool,
) -> pb::Job {
    let deadline = tokio::time::Instant::now() + LONG;
    loop {
        let job = get(jobs, id).await;
        if condition(&job) {
            return job;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "never happened within {LONG:?}: {what}; {job:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The real orchestrator with a small data-plane shape (tiny jobs start training quickly).
pub fn start_orchestrator(dir: &std::path::Path) -> Proc {
    start_orchestrator_named(dir, "orchestrator")
}

/// [`start_orchestrator`] logging to `<name>.log` (a second one on the same directory).
pub fn start_orchestrator_named(dir: &std::path::Path, name: &str) -> Proc {
    let config = write_config(
        dir,
        "orchestrator.toml",
        &format!(
            r#"listen = "127.0.0.1:0"
data_dir = "data"
token = "{TOKEN}"

[local]
restart_limit = 2
restart_backoff_secs = 0.5
stop_timeout_secs = 60.0

[run]
batch_size = 4
seq_len = 16
chunk_steps = 16
samples_per_insert = 4.0
tolerance = 512.0
min_size = 128
publish_every = 5
"#
        ),
    );
    Proc::spawn("hrl-orchestrator", name, &config, dir)
}

pub async fn connect(address: &str) -> Channel {
    Channel::from_shared(format!("http://{address}"))
        .unwrap()
        .connect()
        .await
        .unwrap()
}

/// Opens a WatchJob stream on job `id` (its history, then live updates).
pub async fn watch(jobs: &mut Jobs, id: &str) -> tonic::Streaming<pb::JobUpdate> {
    jobs.watch_job(pb::WatchJobRequest {
        job_id: id.to_string(),
    })
    .await
    .unwrap()
    .into_inner()
}

pub async fn finished(jobs: &mut Jobs, id: &str) -> pb::Job {
    until(jobs, id, "the job finishes", |j| {
        ![pb::JobState::Pending, pb::JobState::Running].contains(&state(j))
    })
    .await
}
