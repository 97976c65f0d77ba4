//! `hrl.v1.JobService` and `hrl.v1.Health`: one handler per method, validation first, then
//! the effect. Handlers read and write only the [`Store`] and ask the [`Launcher`] to start or
//! stop processes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use hrl_proto::v1 as pb;
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::{Request, Response, Status};
use tracing::warn;

use crate::auth::BearerAuth;
use crate::launcher::{LaunchError, Launcher};
use crate::store::{Store, StoreError};
use crate::validate::{validate_scale, validate_with, Admission};

/// ListJobs' page size when the request names none, and the most it gives at once.
pub const DEFAULT_PAGE_SIZE: usize = 100;
pub const MAX_PAGE_SIZE: usize = 1000;

/// How often WatchJob looks for new rows.
const WATCH_POLL: Duration = Duration::from_millis(250);

/// How long, once shutdown begins, [`serve`] waits for calls still in flight (a CancelJob
/// waiting for its job) before it returns without them.
pub const SHUTDOWN_DRAIN: Duration = Duration::from_secs(10);

/// What a WatchJob stream ends with when the orchestrator shuts down.
const SHUTTING_DOWN: &str = "the orchestrator is shutting down: its running jobs stop \
    (their learners write a checkpoint) and resume when it starts again; watch them again \
    then (`hrl experiment run` reuses the jobs that finished)";

impl From<StoreError> for Status {
    fn from(e: StoreError) -> Status {
        Status::internal(e.to_string())
    }
}

fn is_final(state: i32) -> bool {
    [
        pb::JobState::Succeeded,
        pb::JobState::Failed,
        pb::JobState::Cancelled,
    ]
    .iter()
    .any(|s| *s as i32 == state)
}

pub struct JobService {
    store: Arc<Store>,
    launcher: Arc<dyn Launcher>,
    /// `<data_dir>/jobs`: the parent of every job's working directory.
    jobs_dir: std::path::PathBuf,
    /// How long CancelJob waits for the job's processes to stop.
    cancel_wait: Duration,
    /// What SubmitJob's checks need: the data directory, the learners' CUDA devices.
    admission: Admission,
    /// Set once shutdown begins: every WatchJob stream then ends with UNAVAILABLE. A
    /// stream follows its job until the job finishes, and the jobs are stopped only after
    /// the server has drained, so without this a client that follows a running job
    /// (`hrl experiment run`, `hrl status --wait`) held a graceful stop forever.
    stopping: Arc<tokio::sync::watch::Sender<bool>>,
}

impl JobService {
    pub fn new(
        store: Arc<Store>,
        launcher: Arc<dyn Launcher>,
        jobs_dir: std::path::PathBuf,
        cancel_wait: Duration,
        admission: Admission,
    ) -> JobService {
        JobService {
            store,
            launcher,
            jobs_dir,
            cancel_wait,
            admission,
            stopping: Arc::new(tokio::sync::watch::channel(false).0),
        }
    }

    fn job(&self, id: &str) -> Result<pb::Job, Status> {
        if id.is_empty() {
            return Err(Status::invalid_argument("job_id: missing"));
        }
        self.store
            .get_job(id)?
            .ok_or_else(|| Status::not_found(format!("job_id: no job '{id}'")))
    }
}

#[tonic::async_trait]
impl pb::job_service_server::JobService for JobService {
    #[tracing::instrument(skip_all)]
    async fn submit_job(
        &self,
        request: Request<pb::SubmitJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let spec = request.into_inner().spec;
        let plan = validate_with(spec.as_ref(), &self.admission)?;
        let spec = spec.expect("validated");
        let jobs_dir = self.jobs_dir.clone();
        let id = self
            .store
            .insert_job(&spec, |id| jobs_dir.join(id).display().to_string())?;
        if let Err(e) = self.launcher.launch(&id, plan) {
            warn!(job = %id, "launch failed: {e}");
            self.store
                .set_state(&id, pb::JobState::Failed, &format!("launch failed: {e}"))?;
        }
        Ok(Response::new(self.job(&id)?))
    }

    #[tracing::instrument(skip_all)]
    async fn get_job(
        &self,
        request: Request<pb::GetJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        Ok(Response::new(self.job(&request.into_inner().job_id)?))
    }

    #[tracing::instrument(skip_all)]
    async fn list_jobs(
        &self,
        request: Request<pb::ListJobsRequest>,
    ) -> Result<Response<pb::ListJobsResponse>, Status> {
        let request = request.into_inner();
        let state = pb::JobState::try_from(request.state)
            .map_err(|_| Status::invalid_argument("state: not a JobState value"))?;
        let limit = match request.page_size {
            0 => DEFAULT_PAGE_SIZE,
            n if n < 0 => {
                return Err(Status::invalid_argument(format!(
                    "page_size: {n}; must be 0 (the default, {DEFAULT_PAGE_SIZE}) or more"
                )))
            }
            n => (n as usize).min(MAX_PAGE_SIZE),
        };
        let after = match request.page_token.as_str() {
            "" => None,
            token if crate::store::parse_job_name(token).is_some() => Some(token),
            token => {
                return Err(Status::invalid_argument(format!(
                    "page_token: '{}' is not a next_page_token of ListJobs",
                    token.chars().take(64).collect::<String>()
                )))
            }
        };
        let (jobs, more) = self.store.list_jobs_page(state, after, limit)?;
        let next_page_token = match (more, jobs.last()) {
            (true, Some(last)) => last.id.clone(),
            _ => String::new(),
        };
        Ok(Response::new(pb::ListJobsResponse {
            jobs,
            next_page_token,
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn cancel_job(
        &self,
        request: Request<pb::CancelJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let id = request.into_inner().job_id;
        let job = self.job(&id)?;
        if is_final(job.state) {
            return Err(Status::failed_precondition(format!(
                "job_id: '{id}' has already finished ({})",
                pb::JobState::try_from(job.state)
                    .unwrap_or_default()
                    .as_str_name()
            )));
        }
        if !self.launcher.cancel(&id) {
            // No supervisor holds it (it never started): nothing to stop.
            self.store
                .set_state(&id, pb::JobState::Cancelled, "cancelled by request")?;
        }
        let deadline = tokio::time::Instant::now() + self.cancel_wait;
        loop {
            let job = self.job(&id)?;
            if is_final(job.state) || tokio::time::Instant::now() >= deadline {
                return Ok(Response::new(job));
            }
            tokio::time::sleep(WATCH_POLL).await;
        }
    }

    type WatchJobStream = ReceiverStream<Result<pb::JobUpdate, Status>>;

    #[tracing::instrument(skip_all)]
    async fn watch_job(
        &self,
        request: Request<pb::WatchJobRequest>,
    ) -> Result<Response<Self::WatchJobStream>, Status> {
        let id = request.into_inner().job_id;
        let first = self.job(&id)?;
        let store = self.store.clone();
        let (sender, receiver) = tokio::sync::mpsc::channel(64);
        let mut stopping = self.stopping.subscribe();
        let last_word = sender.clone();
        let follow = async move {
            use pb::job_update::Update;
            let send = |update| {
                sender.send(Ok(pb::JobUpdate {
                    update: Some(update),
                }))
            };
            let mut state = first.state;
            if send(Update::Job(first)).await.is_err() {
                return;
            }
            let (mut last_event, mut last_metric) = (0, 0);
            loop {
                // Read the state first: rows written before a final state are then all seen.
                let job = match store.get_job(&id) {
                    Ok(Some(job)) => job,
                    Ok(None) => return,
                    Err(e) => {
                        let _ = sender.send(Err(e.into())).await;
                        return;
                    }
                };
                let rows = store
                    .events_after(&id, last_event)
                    .and_then(|e| Ok((e, store.metrics_after(&id, last_metric)?)));
                let (events, metrics) = match rows {
                    Ok(rows) => rows,
                    Err(e) => {
                        let _ = sender.send(Err(e.into())).await;
                        return;
                    }
                };
                for event in events {
                    last_event = event.id;
                    if send(Update::Event(event)).await.is_err() {
                        return;
                    }
                }
                for metric in metrics {
                    last_metric = metric.id;
                    if send(Update::Metric(metric)).await.is_err() {
                        return;
                    }
                }
                let finished = is_final(job.state);
                if job.state != state || finished {
                    state = job.state;
                    if send(Update::Job(job)).await.is_err() || finished {
                        return;
                    }
                }
                tokio::time::sleep(WATCH_POLL).await;
            }
        };
        tokio::spawn(async move {
            tokio::select! {
                () = follow => {}
                () = async {
                    let _ = stopping.wait_for(|stopping| *stopping).await;
                } => {
                    // Bounded: a client that reads nothing must not hold the stream open.
                    let _ = tokio::time::timeout(
                        Duration::from_secs(1),
                        last_word.send(Err(Status::unavailable(SHUTTING_DOWN))),
                    )
                    .await;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(receiver)))
    }

    #[tracing::instrument(skip_all)]
    async fn scale_job(
        &self,
        request: Request<pb::ScaleJobRequest>,
    ) -> Result<Response<pb::Job>, Status> {
        let request = request.into_inner();
        let job = self.job(&request.job_id)?;
        let actors = validate_scale(request.actors)?;
        if let Some(pb::job_spec::Kind::Evaluate(_)) =
            job.spec.as_ref().and_then(|s| s.kind.as_ref())
        {
            return Err(Status::invalid_argument(format!(
                "job_id: '{}' is an Evaluate job; it has no actors to scale",
                job.id
            )));
        }
        if is_final(job.state) {
            return Err(Status::failed_precondition(format!(
                "job_id: '{}' has already finished ({})",
                job.id,
                pb::JobState::try_from(job.state)
                    .unwrap_or_default()
                    .as_str_name()
            )));
        }
        match self.launcher.scale(&job.id, actors) {
            Ok(()) => {}
            Err(e @ (LaunchError::NotRunning(_) | LaunchError::NotScalable(_))) => {
                return Err(Status::failed_precondition(format!("job_id: {e}")))
            }
            Err(e) => return Err(Status::internal(e.to_string())),
        }
        Ok(Response::new(self.job(&job.id)?))
    }

    #[tracing::instrument(skip_all)]
    async fn get_evaluation(
        &self,
        request: Request<pb::GetEvaluationRequest>,
    ) -> Result<Response<pb::EvaluationTable>, Status> {
        let id = request.into_inner().job_id;
        self.job(&id)?;
        Ok(Response::new(pb::EvaluationTable {
            rows: self.store.evaluations(&id)?,
            top_down: self.store.top_down(&id)?,
            job_id: id,
        }))
    }
}

/// `hrl.v1.Health` of the orchestrator: SERVING until shutdown begins.
pub struct Health {
    stopping: Arc<AtomicBool>,
}

impl Health {
    /// A Health service that answers SERVING (for tests of other servers' plumbing).
    #[cfg(test)]
    pub(crate) fn serving() -> Health {
        Health {
            stopping: Arc::new(AtomicBool::new(false)),
        }
    }
}

#[tonic::async_trait]
impl pb::health_server::Health for Health {
    async fn check(
        &self,
        _request: Request<pb::HealthCheckRequest>,
    ) -> Result<Response<pb::HealthCheckResponse>, Status> {
        let stopping = self.stopping.load(Ordering::SeqCst);
        let (status, detail) = if stopping {
            (
                pb::health_check_response::Status::NotServing,
                "shutting down",
            )
        } else {
            (pb::health_check_response::Status::Serving, "")
        };
        Ok(Response::new(pb::HealthCheckResponse {
            status: status as i32,
            component: "orchestrator".into(),
            detail: detail.into(),
        }))
    }
}

/// Serves JobService (behind the bearer token) and Health on `listener` until `shutdown`
/// completes. Then Health answers NOT_SERVING, no new call is taken, every WatchJob stream
/// ends with UNAVAILABLE, and the calls still in flight get [`SHUTDOWN_DRAIN`] to finish
/// before this returns without them (the caller stops the jobs next, so nothing a client
/// holds open may keep it waiting).
pub async fn serve(
    listener: tokio::net::TcpListener,
    service: JobService,
    token: &str,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), tonic::transport::Error> {
    serve_draining(listener, service, token, shutdown, SHUTDOWN_DRAIN).await
}

/// [`serve`] with the drain bound given (tests shorten it).
pub(crate) async fn serve_draining(
    listener: tokio::net::TcpListener,
    service: JobService,
    token: &str,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    drain: Duration,
) -> Result<(), tonic::transport::Error> {
    let stopping = Arc::new(AtomicBool::new(false));
    let health = Health {
        stopping: stopping.clone(),
    };
    let watches = service.stopping.clone();
    let (began, shutdown_began) = tokio::sync::oneshot::channel::<()>();
    let job_service =
        pb::job_service_server::JobServiceServer::with_interceptor(service, BearerAuth::new(token));
    let server = tonic::transport::Server::builder()
        .add_service(pb::health_server::HealthServer::new(health))
        .add_service(job_service)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async move {
            shutdown.await;
            stopping.store(true, Ordering::SeqCst);
            watches.send_replace(true);
            let _ = began.send(());
        });
    tokio::pin!(server);
    tokio::select! {
        served = &mut server => served,
        () = async {
            if shutdown_began.await.is_err() {
                // The server ended (and dropped its shutdown future) without one.
                std::future::pending::<()>().await;
            }
            tokio::time::sleep(drain).await;
        } => {
            warn!(
                drain_seconds = drain.as_secs_f64(),
                "calls still in flight after shutdown began; stopping without them"
            );
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::launcher::recording::InProcessService;
    use crate::validate::JobPlan;
    use pb::job_service_client::JobServiceClient;
    use tonic::transport::Channel;

    const TOKEN: &str = "test-token";

    struct Fixture {
        service: InProcessService,
        channel: Channel,
    }

    impl std::ops::Deref for Fixture {
        type Target = InProcessService;
        fn deref(&self) -> &InProcessService {
            &self.service
        }
    }

    async fn fixture() -> Fixture {
        let service = InProcessService::start(TOKEN).await;
        let channel = Channel::from_shared(format!("http://{}", service.address))
            .unwrap()
            .connect()
            .await
            .unwrap();
        Fixture { service, channel }
    }

    type Authed = JobServiceClient<
        tonic::service::interceptor::InterceptedService<
            Channel,
            Box<dyn FnMut(Request<()>) -> Result<Request<()>, Status> + Send>,
        >,
    >;

    fn client(channel: &Channel, token: &str) -> Authed {
        let value: tonic::metadata::MetadataValue<_> = format!("Bearer {token}").parse().unwrap();
        let add: Box<dyn FnMut(Request<()>) -> Result<Request<()>, Status> + Send> =
            Box::new(move |mut request: Request<()>| {
                request
                    .metadata_mut()
                    .insert("authorization", value.clone());
                Ok(request)
            });
        JobServiceClient::with_interceptor(channel.clone(), add)
    }

    fn train(steps: i64) -> pb::SubmitJobRequest {
        pb::SubmitJobRequest {
            spec: Some(pb::JobSpec {
                kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
                    agent: "dreamerv3".into(),
                    task: "walker_speed".into(),
                    preset: "tiny".into(),
                    steps,
                    actors: 1,
                    ..Default::default()
                })),
            }),
        }
    }

    fn counts(store: &Store) -> [i64; 4] {
        ["jobs", "events", "metrics", "processes"].map(|t| store.count(t).unwrap())
    }

    #[tokio::test]
    async fn list_jobs_pages_through_every_job_once_and_refuses_bad_pages() {
        let f = fixture().await;
        let mut c = client(&f.channel, TOKEN);
        for steps in 1..=5 {
            c.submit_job(train(steps)).await.unwrap();
        }
        let page = |size: i32, token: &str| {
            let mut c = client(&f.channel, TOKEN);
            let request = pb::ListJobsRequest {
                page_size: size,
                page_token: token.to_string(),
                ..Default::default()
            };
            async move { c.list_jobs(request).await }
        };
        let ids =
            |r: &pb::ListJobsResponse| r.jobs.iter().map(|j| j.id.clone()).collect::<Vec<_>>();
        let first = page(2, "").await.unwrap().into_inner();
        assert_eq!(ids(&first), ["job-1", "job-2"]);
        assert_eq!(first.next_page_token, "job-2");
        let second = page(2, &first.next_page_token).await.unwrap().into_inner();
        assert_eq!(ids(&second), ["job-3", "job-4"]);
        let last = page(2, &second.next_page_token).await.unwrap().into_inner();
        assert_eq!(ids(&last), ["job-5"]);
        assert_eq!(last.next_page_token, "", "the last page has no token");
        // The default page holds all five; exactly five in pages of 5: no empty next page.
        let all = page(0, "").await.unwrap().into_inner();
        assert_eq!((all.jobs.len(), all.next_page_token.as_str()), (5, ""));
        assert_eq!(page(5, "").await.unwrap().into_inner().next_page_token, "");
        for (size, token, field) in [
            (-1, "", "page_size"),
            (2, "abc", "page_token"),
            (2, "job-x", "page_token"),
        ] {
            let status = page(size, token).await.unwrap_err();
            assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
            assert!(status.message().starts_with(field), "{status:?}");
        }
    }

    #[tokio::test]
    async fn calls_without_the_right_token_are_refused_and_change_nothing() {
        let f = fixture().await;
        let before = counts(&f.store);
        let mut anonymous = JobServiceClient::new(f.channel.clone());
        let status = anonymous.submit_job(train(10)).await.unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated, "{status:?}");
        assert!(status.message().contains("authorization"), "{status:?}");
        let status = anonymous
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        let status = client(&f.channel, "wrong")
            .submit_job(train(10))
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::Unauthenticated);
        assert_eq!(status.message(), "wrong bearer token");
        assert_eq!(counts(&f.store), before);
        assert!(f.launcher.launched.lock().unwrap().is_empty());

        // Health needs no token.
        let mut health = pb::health_client::HealthClient::new(f.channel.clone());
        let reply = health
            .check(pb::HealthCheckRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            reply.status,
            pb::health_check_response::Status::Serving as i32
        );
        assert_eq!(reply.component, "orchestrator");
    }

    #[tokio::test]
    async fn invalid_requests_name_the_field_and_leave_the_store_unchanged() {
        let f = fixture().await;
        let mut jobs = client(&f.channel, TOKEN);
        let before = counts(&f.store);
        let cases = [
            (train(0), tonic::Code::InvalidArgument, "train.steps"),
            (train(-3), tonic::Code::InvalidArgument, "train.steps"),
            (
                pb::SubmitJobRequest { spec: None },
                tonic::Code::InvalidArgument,
                "spec",
            ),
            (
                pb::SubmitJobRequest {
                    spec: Some(pb::JobSpec {
                        kind: Some(pb::job_spec::Kind::Finetune(pb::FineTuneJob {
                            checkpoint: "/no/such/step-1.ckpt".into(),
                            task: "walker_speed".into(),
                            freeze: vec!["wm".into()],
                            steps: 5,
                            ..Default::default()
                        })),
                    }),
                },
                tonic::Code::NotFound,
                "finetune.checkpoint",
            ),
        ];
        for (request, code, field) in cases {
            let status = jobs.submit_job(request).await.unwrap_err();
            assert_eq!(status.code(), code, "{status:?}");
            assert!(
                status.message().starts_with(&format!("{field}: ")),
                "{status:?}"
            );
        }
        let status = jobs
            .get_job(pb::GetJobRequest {
                job_id: "job-99".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::NotFound);
        assert_eq!(
            counts(&f.store),
            before,
            "refused requests changed the store"
        );
        assert!(f.launcher.launched.lock().unwrap().is_empty());

        // A valid one is stored PENDING and handed to the launcher.
        let job = jobs.submit_job(train(10)).await.unwrap().into_inner();
        assert_eq!(job.id, "job-1");
        assert_eq!(job.state, pb::JobState::Pending as i32);
        assert_eq!(job.work_dir, "/data/jobs/job-1");
        assert_eq!(f.store.count("jobs").unwrap(), before[0] + 1);
        let launched = f.launcher.launched.lock().unwrap().clone();
        assert_eq!(launched.len(), 1);
        let JobPlan::Train(plan) = &launched[0].1 else {
            panic!("{launched:?}")
        };
        assert_eq!((launched[0].0.as_str(), plan.max_updates), ("job-1", 10));
        let listed = jobs
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            listed
                .jobs
                .iter()
                .map(|j| j.id.as_str())
                .collect::<Vec<_>>(),
            ["job-1"]
        );
    }

    /// A JobService on 127.0.0.1:0 whose shutdown the test fires, with `drain` as the bound
    /// on calls in flight and `cancel_wait` as CancelJob's wait.
    async fn stoppable(
        drain: Duration,
        cancel_wait: Duration,
    ) -> (
        Channel,
        Arc<crate::launcher::recording::RecordingLauncher>,
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    ) {
        let launcher = Arc::new(crate::launcher::recording::RecordingLauncher::default());
        let service = JobService::new(
            Arc::new(Store::in_memory().unwrap()),
            launcher.clone(),
            "/data/jobs".into(),
            cancel_wait,
            Admission::default(),
        );
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let served = tokio::spawn(serve_draining(
            listener,
            service,
            TOKEN,
            async {
                let _ = stopped.await;
            },
            drain,
        ));
        let channel = Channel::from_shared(format!("http://{address}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        (channel, launcher, stop, served)
    }

    /// A client following a running job (as `hrl experiment run` does) does not hold a
    /// graceful stop: its stream ends with UNAVAILABLE saying why, and the server returns at
    /// once, well before the drain bound (before, it waited for the job to finish, which
    /// could not happen: the jobs are stopped after the server returns).
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn shutdown_ends_every_watch_stream_and_serve_returns_without_waiting_for_the_jobs() {
        let (channel, _launcher, stop, served) =
            stoppable(Duration::from_secs(120), Duration::from_secs(1)).await;
        let mut c = client(&channel, TOKEN);
        let job = c.submit_job(train(10)).await.unwrap().into_inner();
        let mut streams = Vec::new();
        for _ in 0..2 {
            let mut stream = c
                .watch_job(pb::WatchJobRequest {
                    job_id: job.id.clone(),
                })
                .await
                .unwrap()
                .into_inner();
            let first = stream.message().await.unwrap().unwrap();
            assert!(
                matches!(first.update, Some(pb::job_update::Update::Job(ref j)) if j.id == job.id),
                "{first:?}"
            );
            streams.push(stream);
        }
        stop.send(()).unwrap();
        for mut stream in streams {
            let ended = tokio::time::timeout(Duration::from_secs(10), async {
                loop {
                    match stream.message().await {
                        Ok(Some(_)) => continue,
                        other => return other,
                    }
                }
            })
            .await
            .expect("the watch stream did not end within 10 s of shutdown");
            let status = ended.unwrap_err();
            assert_eq!(status.code(), tonic::Code::Unavailable, "{status:?}");
            assert!(status.message().contains("shutting down"), "{status:?}");
        }
        let started = std::time::Instant::now();
        tokio::time::timeout(Duration::from_secs(10), served)
            .await
            .expect("serve did not return within 10 s of shutdown (the drain bound is 120 s)")
            .unwrap()
            .unwrap();
        assert!(started.elapsed() < Duration::from_secs(10));
        // A new call after shutdown is not served.
        let refused = tokio::time::timeout(
            Duration::from_secs(10),
            client(&channel, TOKEN).get_job(pb::GetJobRequest { job_id: job.id }),
        )
        .await
        .expect("a call after shutdown hung");
        assert!(refused.is_err(), "{refused:?}");
    }

    /// A call that would outlast the stop (a CancelJob waiting for a job that does not stop)
    /// holds serve no longer than the drain bound.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_call_still_in_flight_holds_shutdown_only_as_long_as_the_drain_bound() {
        let drain = Duration::from_millis(500);
        let (channel, launcher, stop, served) = stoppable(drain, Duration::from_secs(300)).await;
        launcher
            .holds_jobs
            .store(true, std::sync::atomic::Ordering::SeqCst);
        let mut c = client(&channel, TOKEN);
        let job = c.submit_job(train(10)).await.unwrap().into_inner();
        let mut cancelling = client(&channel, TOKEN);
        let cancel = tokio::spawn(async move {
            cancelling
                .cancel_job(pb::CancelJobRequest { job_id: job.id })
                .await
        });
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert!(!cancel.is_finished(), "CancelJob should wait for its job");
        let started = std::time::Instant::now();
        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(20), served)
            .await
            .expect("serve did not return within 20 s of shutdown (the drain bound is 0.5 s)")
            .unwrap()
            .unwrap();
        let took = started.elapsed();
        assert!(took >= drain, "returned before the drain bound: {took:?}");
        assert!(took < Duration::from_secs(20), "{took:?}");
        cancel.abort();
    }
}
