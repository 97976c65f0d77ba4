//! The Kubernetes launcher against a mock API server: a real HTTP server on 127.0.0.1 that
//! keeps the objects it is sent, answers as the API server does (the object back with a uid
//! and resourceVersion on POST, lists filtered by label selector, merge patches, deletes),
//! serves pod logs and Job statuses that a test sets, and records every request.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{header, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use serde_json::{json, Value};

use super::*;
use crate::validate::{EvalPlan, JobPlan};

/// One request the mock received.
#[derive(Clone, Debug)]
struct Recorded {
    method: String,
    path: String,
    query: BTreeMap<String, String>,
    body: Option<Value>,
}

#[derive(Default)]
struct MockState {
    requests: Vec<Recorded>,
    /// Objects by item path (`.../namespaces/<ns>/<resource>/<name>`).
    objects: BTreeMap<String, Value>,
    /// Job statuses by Job name, merged into every GET of that Job.
    job_status: BTreeMap<String, Value>,
    /// Pod logs by pod name.
    logs: BTreeMap<String, String>,
    uid: u64,
}

#[derive(Clone, Default)]
struct Mock(Arc<Mutex<MockState>>);

impl Mock {
    fn state(&self) -> std::sync::MutexGuard<'_, MockState> {
        self.0.lock().unwrap()
    }

    fn requests(&self) -> Vec<Recorded> {
        self.state().requests.clone()
    }

    fn set_job_status(&self, name: &str, status: Value) {
        self.state().job_status.insert(name.to_string(), status);
    }

    /// A pod as a Job's controller would create it, with its log.
    fn add_pod(&self, namespace: &str, name: &str, labels: Value, phase: &str, log: &str) {
        let mut state = self.state();
        state.objects.insert(
            format!("/api/v1/namespaces/{namespace}/pods/{name}"),
            json!({
                "apiVersion": "v1", "kind": "Pod",
                "metadata": {"name": name, "namespace": namespace, "labels": labels},
                "status": {"phase": phase}
            }),
        );
        state.logs.insert(name.to_string(), log.to_string());
    }
}

/// Starts the mock on a free port of 127.0.0.1 (on its own thread and runtime, like a
/// separate server); returns its URL.
fn start_mock(mock: Mock) -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(listener).unwrap();
            let app = axum::Router::new().fallback(handle).with_state(mock);
            axum::serve(listener, app).await.unwrap();
        });
    });
    url
}

fn percent_decode(text: &str) -> String {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match bytes[i] {
            b'%' if i + 2 < bytes.len() => {
                let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).unwrap();
                out.push(u8::from_str_radix(hex, 16).unwrap());
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            b => {
                out.push(b);
                i += 1;
            }
        }
    }
    String::from_utf8(out).unwrap()
}

fn parse_query(uri: &Uri) -> BTreeMap<String, String> {
    uri.query()
        .unwrap_or_default()
        .split('&')
        .filter(|pair| !pair.is_empty())
        .map(|pair| {
            let (key, value) = pair.split_once('=').unwrap_or((pair, ""));
            (percent_decode(key), percent_decode(value))
        })
        .collect()
}

/// Whether `object`'s labels satisfy every `key=value` term of `selector`.
fn matches(object: &Value, selector: Option<&String>) -> bool {
    let Some(selector) = selector else {
        return true;
    };
    selector.split(',').all(|term| {
        let (key, value) = term.split_once('=').expect("equality selectors only");
        object["metadata"]["labels"][key].as_str() == Some(value)
    })
}

fn json_response(code: StatusCode, body: Value) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "application/json")],
        body.to_string(),
    )
        .into_response()
}

fn status(code: StatusCode, reason: &str, message: String) -> Response {
    json_response(
        code,
        json!({"apiVersion": "v1", "kind": "Status", "status": "Failure",
               "reason": reason, "message": message, "code": code.as_u16()}),
    )
}

/// JSON merge patch (RFC 7386).
fn merge(target: &mut Value, patch: &Value) {
    match (target.as_object_mut(), patch.as_object()) {
        (Some(target), Some(patch)) => {
            for (key, value) in patch {
                if value.is_null() {
                    target.remove(key);
                } else {
                    merge(target.entry(key.clone()).or_insert(Value::Null), value);
                }
            }
        }
        _ => *target = patch.clone(),
    }
}

async fn handle(State(mock): State<Mock>, method: Method, uri: Uri, body: Bytes) -> Response {
    let path = uri.path().to_string();
    let query = parse_query(&uri);
    let body: Option<Value> = (!body.is_empty()).then(|| serde_json::from_slice(&body).unwrap());
    let mut state = mock.state();
    state.requests.push(Recorded {
        method: method.to_string(),
        path: path.clone(),
        query: query.clone(),
        body: body.clone(),
    });
    let parts: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    let Some(at) = parts.iter().position(|p| *p == "namespaces") else {
        return status(
            StatusCode::NOT_FOUND,
            "NotFound",
            format!("{path}: not mocked"),
        );
    };
    let (resource, name, sub) = (parts.get(at + 2), parts.get(at + 3), parts.get(at + 4));
    let Some(resource) = resource else {
        return status(
            StatusCode::NOT_FOUND,
            "NotFound",
            format!("{path}: not mocked"),
        );
    };
    let collection = format!("/{}", parts[..at + 3].join("/"));
    let selector = query.get("labelSelector");
    let list = |items: Vec<Value>| {
        json_response(
            StatusCode::OK,
            json!({"apiVersion": "v1", "kind": "List",
                   "metadata": {"resourceVersion": "7"}, "items": items}),
        )
    };
    match (method.clone(), name, sub) {
        (Method::POST, None, None) => {
            let mut object = body.expect("a POST carries the object");
            let name = object["metadata"]["name"].as_str().unwrap().to_string();
            let key = format!("{collection}/{name}");
            if state.objects.contains_key(&key) {
                return status(
                    StatusCode::CONFLICT,
                    "AlreadyExists",
                    format!("{resource} \"{name}\" already exists"),
                );
            }
            state.uid += 1;
            object["metadata"]["uid"] = json!(format!("uid-{}", state.uid));
            object["metadata"]["resourceVersion"] = json!("1");
            state.objects.insert(key, object.clone());
            json_response(StatusCode::CREATED, object)
        }
        (Method::GET, None, None) => {
            let items = state
                .objects
                .iter()
                .filter(|(key, object)| {
                    key.rsplit_once('/').map(|(c, _)| c) == Some(collection.as_str())
                        && matches(object, selector)
                })
                .map(|(_, object)| object.clone())
                .collect();
            list(items)
        }
        (Method::GET, Some(name), Some(&"log")) => match state.logs.get(*name) {
            Some(log) => (StatusCode::OK, log.clone()).into_response(),
            None => status(StatusCode::NOT_FOUND, "NotFound", format!("pod {name}")),
        },
        (Method::GET, Some(name), None) => {
            let key = format!("{collection}/{name}");
            let Some(mut object) = state.objects.get(&key).cloned() else {
                return status(StatusCode::NOT_FOUND, "NotFound", key);
            };
            if *resource == "jobs" {
                if let Some(job_status) = state.job_status.get(*name) {
                    object["status"] = job_status.clone();
                }
            }
            json_response(StatusCode::OK, object)
        }
        (Method::PATCH, Some(name), None) => {
            let key = format!("{collection}/{name}");
            let patch = body.expect("a PATCH carries a patch");
            let Some(object) = state.objects.get_mut(&key) else {
                return status(StatusCode::NOT_FOUND, "NotFound", key);
            };
            merge(object, &patch);
            json_response(StatusCode::OK, object.clone())
        }
        (Method::DELETE, Some(name), None) => {
            let key = format!("{collection}/{name}");
            match state.objects.remove(&key) {
                Some(object) => json_response(StatusCode::OK, object),
                None => status(StatusCode::NOT_FOUND, "NotFound", key),
            }
        }
        (Method::DELETE, None, None) => {
            let keys: Vec<String> = state
                .objects
                .iter()
                .filter(|(key, object)| {
                    key.rsplit_once('/').map(|(c, _)| c) == Some(collection.as_str())
                        && matches(object, selector)
                })
                .map(|(key, _)| key.clone())
                .collect();
            let items = keys
                .iter()
                .filter_map(|key| state.objects.remove(key))
                .collect();
            list(items)
        }
        _ => status(
            StatusCode::METHOD_NOT_ALLOWED,
            "MethodNotAllowed",
            format!("{method} {path}"),
        ),
    }
}

const NAMESPACE: &str = "hrl-test";

fn kube_config(url: &str) -> KubernetesConfig {
    KubernetesConfig {
        namespace: NAMESPACE.into(),
        image: "registry.example/hrl:7".into(),
        api_url: url.into(),
        poll_secs: 0.02,
        ..KubernetesConfig::default()
    }
}

fn train_plan(actors: i32) -> JobPlan {
    let spec = pb::JobSpec {
        kind: Some(pb::job_spec::Kind::Train(pb::TrainJob {
            agent: "dreamerv3".into(),
            task: "walker_speed".into(),
            preset: "tiny".into(),
            steps: 10,
            actors,
            seed: 4,
            ..Default::default()
        })),
    };
    crate::validate::validate(Some(&spec)).unwrap()
}

fn eval_plan(data_dir: &Path) -> JobPlan {
    JobPlan::Evaluate(EvalPlan {
        agent: hrl_agent::AgentKind::Dreamerv3,
        checkpoint: data_dir.join("jobs/job-1/learner/checkpoints/step-10.ckpt"),
        task: crate::catalog::task("walker_speed").unwrap(),
        episodes: 1,
        seed: 3,
        policy: "sample",
        layout: None,
        action_repeat: 2,
    })
}

/// A store with one PENDING job of `spec`'s kind, its work dir under `data_dir`.
fn store_with_job(data_dir: &Path, spec: pb::job_spec::Kind) -> (Arc<Store>, String) {
    let store = Arc::new(Store::in_memory().unwrap());
    let spec = pb::JobSpec { kind: Some(spec) };
    let id = store
        .insert_job(&spec, |id| {
            data_dir.join("jobs").join(id).display().to_string()
        })
        .unwrap();
    (store, id)
}

fn train_kind() -> pb::job_spec::Kind {
    pb::job_spec::Kind::Train(pb::TrainJob::default())
}

/// Waits (up to a minute, for slow machines) until `done` holds; panics naming `what`.
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn job_state(store: &Store, job: &str) -> pb::JobState {
    pb::JobState::try_from(store.get_job(job).unwrap().unwrap().state).unwrap()
}

fn posts(mock: &Mock) -> Vec<(String, Value)> {
    mock.requests()
        .into_iter()
        .filter(|r| r.method == "POST")
        .map(|r| (r.path, r.body.unwrap()))
        .collect()
}

fn assert_labels(object: &Value, job: &str, component: &str) {
    let labels = &object["metadata"]["labels"];
    assert_eq!(labels[PART_OF_LABEL], "hrl", "{object}");
    assert_eq!(labels[JOB_LABEL], job, "{object}");
    assert_eq!(labels[COMPONENT_LABEL], component, "{object}");
}

/// A mock API server, a store with one Train job and a launcher that has launched it with
/// `actors` actors and recorded it RUNNING. The tempdir is the data directory.
fn running_train_job(
    actors: i32,
) -> (
    Mock,
    tempfile::TempDir,
    Arc<Store>,
    String,
    KubernetesLauncher,
) {
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let (store, job) = store_with_job(data.path(), train_kind());
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    launcher.launch(&job, train_plan(actors)).unwrap();
    wait_for("RUNNING", || {
        job_state(&store, &job) == pb::JobState::Running
    });
    (mock, data, store, job, launcher)
}

#[test]
fn a_train_job_creates_its_objects_with_labels_replicas_and_grpc_addresses() {
    let (mock, data, _store, job, launcher) = running_train_job(3);

    let posts = posts(&mock);
    let created: Vec<(&str, &str, &str)> = posts
        .iter()
        .map(|(path, body)| {
            (
                path.as_str(),
                body["kind"].as_str().unwrap(),
                body["metadata"]["name"].as_str().unwrap(),
            )
        })
        .collect();
    let ns = NAMESPACE;
    assert_eq!(
        created,
        [
            (
                format!("/apis/networking.k8s.io/v1/namespaces/{ns}/networkpolicies").as_str(),
                "NetworkPolicy",
                "hrl-job-1-ingress"
            ),
            (
                format!("/api/v1/namespaces/{ns}/secrets").as_str(),
                "Secret",
                "hrl-job-1-credentials"
            ),
            (
                format!("/api/v1/namespaces/{ns}/configmaps").as_str(),
                "ConfigMap",
                "hrl-job-1-config"
            ),
            (
                format!("/api/v1/namespaces/{ns}/services").as_str(),
                "Service",
                "hrl-job-1-replay"
            ),
            (
                format!("/apis/apps/v1/namespaces/{ns}/statefulsets").as_str(),
                "StatefulSet",
                "hrl-job-1-replay"
            ),
            (
                format!("/api/v1/namespaces/{ns}/services").as_str(),
                "Service",
                "hrl-job-1-learner"
            ),
            (
                format!("/apis/batch/v1/namespaces/{ns}/jobs").as_str(),
                "Job",
                "hrl-job-1-learner"
            ),
            (
                format!("/apis/apps/v1/namespaces/{ns}/deployments").as_str(),
                "Deployment",
                "hrl-job-1-actor"
            ),
        ]
    );
    let components = [
        "network-policy",
        "credentials",
        "config",
        "replay",
        "replay",
        "learner",
        "learner",
        "actor",
    ];
    for ((_, body), component) in posts.iter().zip(components) {
        assert_eq!(body["metadata"]["namespace"], ns, "{body}");
        assert_labels(body, &job, component);
    }
    let by_kind = |kind: &str| &posts.iter().find(|(_, b)| b["kind"] == kind).unwrap().1;

    // The job's credentials: a fresh key and the actor token it makes; each pod gets only
    // its own, by reference to the Secret (the pod specs hold no secret values).
    let secret = &by_kind("Secret")["stringData"];
    let key = hrl_proto::credential::JobKey::from_hex(secret["job-key"].as_str().unwrap()).unwrap();
    // The actors' token is the job's shared one, bound to no actor id: each pod registers
    // with replay for an id and a token of its own.
    assert_eq!(
        key.verify(secret["actor-token"].as_str().unwrap()),
        Ok(hrl_proto::credential::Identity {
            role: hrl_proto::credential::Role::Actor,
            actor_id: None
        })
    );
    let env_of = |kind: &str| -> Vec<(String, String)> {
        let body = by_kind(kind);
        let text = body.to_string();
        assert!(!text.contains(&key.to_hex()), "{kind} holds the key itself");
        body["spec"]["template"]["spec"]["containers"][0]["env"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|e| {
                let from = &e["valueFrom"]["secretKeyRef"];
                from.is_object().then(|| {
                    assert_eq!(from["name"], "hrl-job-1-credentials");
                    (
                        e["name"].as_str().unwrap().to_string(),
                        from["key"].as_str().unwrap().to_string(),
                    )
                })
            })
            .collect()
    };
    let server = vec![("HRL_JOB_KEY".to_string(), "job-key".to_string())];
    assert_eq!(env_of("StatefulSet"), server);
    assert_eq!(env_of("Job"), server);
    assert_eq!(
        env_of("Deployment"),
        [("HRL_JOB_TOKEN".to_string(), "actor-token".to_string())]
    );

    let deployment = by_kind("Deployment");
    assert_eq!(deployment["spec"]["replicas"], 3);
    let actor = &deployment["spec"]["template"]["spec"]["containers"][0];
    assert_eq!(actor["image"], "registry.example/hrl:7");
    assert_labels(&deployment["spec"]["template"], &job, "actor");
    // Every pod runs the one config as it is; no pod picks its own actor id.
    assert_eq!(
        actor["command"],
        json!([
            "hrl-actor",
            "--config",
            "/etc/hrl/actor.toml",
            "--log-format",
            "json"
        ])
    );
    assert!(!actor.to_string().contains("cksum"), "{actor}");

    let statefulset = by_kind("StatefulSet");
    let claim = &statefulset["spec"]["volumeClaimTemplates"][0];
    assert_eq!(claim["metadata"]["name"], "replay-log");
    assert_eq!(claim["spec"]["resources"]["requests"]["storage"], "20Gi");
    let mounts = &statefulset["spec"]["template"]["spec"]["containers"][0]["volumeMounts"];
    assert!(
        mounts
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["name"] == "replay-log" && m["mountPath"] == REPLAY_LOG_DIR),
        "{mounts}"
    );

    let learner = by_kind("Job");
    let volumes = &learner["spec"]["template"]["spec"]["volumes"];
    assert!(
        volumes
            .as_array()
            .unwrap()
            .iter()
            .any(|v| v["persistentVolumeClaim"]["claimName"] == "hrl-data"),
        "{volumes}"
    );
    // The learner sees its own run dir of the data volume, not the volume.
    let mounts = learner["spec"]["template"]["spec"]["containers"][0]["volumeMounts"]
        .as_array()
        .unwrap();
    let data_mounts: Vec<_> = mounts.iter().filter(|m| m["name"] == "data").collect();
    assert_eq!(data_mounts.len(), 1, "{mounts:?}");
    assert_eq!(data_mounts[0]["subPath"], "jobs/job-1/learner");
    assert_eq!(
        data_mounts[0]["mountPath"],
        data.path().join("jobs/job-1/learner").display().to_string()
    );

    // Only the job's own pods may connect to its pods.
    let policy = by_kind("NetworkPolicy");
    assert_eq!(policy["spec"]["policyTypes"], json!(["Ingress"]));
    assert_eq!(policy["spec"]["podSelector"]["matchLabels"][JOB_LABEL], job);
    let from = &policy["spec"]["ingress"][0]["from"];
    assert_eq!(from.as_array().unwrap().len(), 1, "{from}");
    assert_eq!(from[0]["podSelector"]["matchLabels"][JOB_LABEL], job);

    let files = &by_kind("ConfigMap")["data"];
    let actor_toml: toml::Table = files["actor.toml"].as_str().unwrap().parse().unwrap();
    assert_eq!(actor_toml["replay"]["transport"].as_str(), Some("grpc"));
    assert_eq!(
        actor_toml["replay"]["address"].as_str(),
        Some("hrl-job-1-replay:50051")
    );
    assert_eq!(actor_toml["params"]["transport"].as_str(), Some("grpc"));
    assert_eq!(
        actor_toml["params"]["address"].as_str(),
        Some("hrl-job-1-learner:50061")
    );
    assert_eq!(actor_toml["run_dir"].as_str(), Some(ACTOR_RUN_DIR));
    assert_eq!(
        actor_toml["actor_id"].as_integer(),
        Some(0),
        "replay assigns each pod its id"
    );
    let learner_toml: toml::Table = files["learner.toml"].as_str().unwrap().parse().unwrap();
    assert_eq!(
        learner_toml["replay"]["address"].as_str(),
        Some("hrl-job-1-replay:50051")
    );
    assert_eq!(
        learner_toml["params"]["grpc_listen"].as_str(),
        Some("0.0.0.0:50061")
    );
    assert_eq!(learner_toml["params"]["shm_service"].as_str(), Some(""));

    // TLS between the pods, on by default: a fresh CA and server certificate in the Secret,
    // the servers serve behind it, the clients trust that CA; the actors' pods get the CA
    // file alone, never the servers' key.
    let secret = &by_kind("Secret")["stringData"];
    for (item, begins) in [
        ("tls-ca.pem", "-----BEGIN CERTIFICATE-----"),
        ("tls-cert.pem", "-----BEGIN CERTIFICATE-----"),
        ("tls-key.pem", "-----BEGIN PRIVATE KEY-----"),
    ] {
        assert!(secret[item].as_str().unwrap().starts_with(begins), "{item}");
    }
    let replay_toml: toml::Table = files["replay.toml"].as_str().unwrap().parse().unwrap();
    let pem = |name: &str| toml::Value::from(format!("/etc/hrl-tls/{name}"));
    assert_eq!(replay_toml["server"]["tls"]["cert"], pem("cert.pem"));
    assert_eq!(replay_toml["server"]["tls"]["key"], pem("key.pem"));
    assert_eq!(learner_toml["params"]["tls"]["cert"], pem("cert.pem"));
    assert_eq!(learner_toml["replay"]["tls"]["ca"], pem("ca.pem"));
    assert_eq!(actor_toml["replay"]["tls"]["ca"], pem("ca.pem"));
    assert_eq!(actor_toml["params"]["tls"]["ca"], pem("ca.pem"));
    let tls_items = |kind: &str| -> Vec<String> {
        let volumes = by_kind(kind)["spec"]["template"]["spec"]["volumes"]
            .as_array()
            .unwrap()
            .clone();
        let tls = volumes
            .iter()
            .find(|v| v["name"] == "tls")
            .expect("a tls volume");
        assert_eq!(tls["secret"]["secretName"], "hrl-job-1-credentials");
        tls["secret"]["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| i["path"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(tls_items("StatefulSet"), ["ca.pem", "cert.pem", "key.pem"]);
    assert_eq!(tls_items("Job"), ["ca.pem", "cert.pem", "key.pem"]);
    assert_eq!(tls_items("Deployment"), ["ca.pem"]);
    let key_pem = secret["tls-key.pem"].as_str().unwrap();
    for kind in ["StatefulSet", "Job", "Deployment", "ConfigMap"] {
        assert!(
            !by_kind(kind).to_string().contains(&key_pem[30..90]),
            "{kind} holds the TLS key itself"
        );
    }
    let run_dir = data.path().join("jobs/job-1/learner");
    assert_eq!(
        learner_toml["run_dir"].as_str(),
        Some(run_dir.display().to_string().as_str())
    );
    let replay_toml: toml::Table = files["replay.toml"].as_str().unwrap().parse().unwrap();
    assert_eq!(
        replay_toml["server"]["grpc_listen"].as_str(),
        Some("0.0.0.0:50051")
    );
    assert_eq!(replay_toml["server"]["shm_enabled"].as_bool(), Some(false));
    assert_eq!(replay_toml["log"]["dir"].as_str(), Some(REPLAY_LOG_DIR));
    launcher.shutdown("test over");
}

#[test]
fn scale_patches_replicas_and_cancel_deletes_by_the_job_label() {
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let (store, job) = store_with_job(data.path(), train_kind());
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    assert!(matches!(
        launcher.scale(&job, 5),
        Err(LaunchError::NotRunning(_))
    ));
    launcher.launch(&job, train_plan(3)).unwrap();
    wait_for("RUNNING", || {
        job_state(&store, &job) == pb::JobState::Running
    });

    launcher.scale(&job, 5).unwrap();
    let deployment = format!("/apis/apps/v1/namespaces/{NAMESPACE}/deployments/hrl-job-1-actor");
    wait_for("the scale PATCH", || {
        mock.requests()
            .iter()
            .any(|r| r.method == "PATCH" && r.path == deployment)
    });
    let patch = mock
        .requests()
        .into_iter()
        .find(|r| r.method == "PATCH")
        .unwrap();
    assert_eq!(patch.path, deployment);
    assert_eq!(patch.body, Some(json!({"spec": {"replicas": 5}})));
    let stored = mock.state().objects[&deployment].clone();
    assert_eq!(stored["spec"]["replicas"], 5);

    assert!(launcher.cancel(&job));
    wait_for("CANCELLED", || {
        job_state(&store, &job) == pb::JobState::Cancelled
    });
    let selector = format!("{PART_OF_LABEL}=hrl,{JOB_LABEL}={job}");
    let deletes: Vec<(String, Option<String>)> = mock
        .requests()
        .into_iter()
        .filter(|r| r.method == "DELETE")
        .map(|r| (r.path, r.query.get("labelSelector").cloned()))
        .collect();
    let ns = NAMESPACE;
    let collection = |path: String| (path, Some(selector.clone()));
    assert_eq!(
        deletes,
        [
            collection(format!("/apis/apps/v1/namespaces/{ns}/deployments")),
            collection(format!("/apis/batch/v1/namespaces/{ns}/jobs")),
            collection(format!("/apis/apps/v1/namespaces/{ns}/statefulsets")),
            (
                format!("/api/v1/namespaces/{ns}/services/hrl-job-1-learner"),
                None
            ),
            (
                format!("/api/v1/namespaces/{ns}/services/hrl-job-1-replay"),
                None
            ),
            collection(format!("/api/v1/namespaces/{ns}/configmaps")),
            collection(format!("/api/v1/namespaces/{ns}/secrets")),
            collection(format!(
                "/apis/networking.k8s.io/v1/namespaces/{ns}/networkpolicies"
            )),
        ]
    );
    let service_list = mock
        .requests()
        .into_iter()
        .find(|r| r.method == "GET" && r.path.ends_with("/services"))
        .unwrap();
    assert_eq!(service_list.query.get("labelSelector"), Some(&selector));
    assert!(
        mock.state().objects.is_empty(),
        "every object of the job is gone"
    );
    assert_eq!(
        store.get_job(&job).unwrap().unwrap().reason,
        "cancelled by request"
    );
    assert!(!launcher.cancel(&job), "a finished job is not running");
}

/// An orchestrator that dies leaves its job's objects to run on (nothing deletes them). The
/// next one resumes the job: each object still there is adopted as it is (same uid: not
/// replaced), one deleted meanwhile is created again, and the job is supervised to its end
/// as before.
#[test]
fn a_resumed_job_adopts_the_objects_that_ran_on_and_creates_the_missing_ones() {
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let (store, job) = store_with_job(data.path(), train_kind());
    let launcher = || {
        KubernetesLauncher::new(
            store.clone(),
            kube_config(&url),
            RunShape::default(),
            data.path().to_path_buf(),
        )
        .unwrap()
    };
    let first = launcher();
    first.launch(&job, train_plan(2)).unwrap();
    let deployment = format!("/apis/apps/v1/namespaces/{NAMESPACE}/deployments/hrl-job-1-actor");
    wait_for("RUNNING with every object", || {
        job_state(&store, &job) == pb::JobState::Running
            && mock.state().objects.contains_key(&deployment)
    });
    // The orchestrator dies: its runtime stops; nothing is deleted.
    drop(first);
    let before = mock.state().objects.clone();
    assert!(before.len() >= 7, "{:?}", before.keys());
    // Deleted by hand while no orchestrator ran.
    mock.state().objects.remove(&deployment);

    let second = launcher();
    second.resume(&job, train_plan(2)).unwrap();
    wait_for("the actor Deployment created again", || {
        mock.state().objects.contains_key(&deployment)
    });
    let after = mock.state().objects.clone();
    assert_eq!(
        after.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>()
    );
    for (key, object) in &before {
        let (was, is) = (&object["metadata"]["uid"], &after[key]["metadata"]["uid"]);
        if key == &deployment {
            assert_ne!(was, is, "{key} was not created again");
        } else {
            assert_eq!(was, is, "{key} was replaced instead of adopted");
        }
    }
    let events: Vec<String> = store
        .events_after(&job, 0)
        .unwrap()
        .into_iter()
        .map(|e| e.message)
        .collect();
    let adopted = events.iter().filter(|m| m.contains("adopted")).count();
    assert_eq!(adopted, before.len() - 1, "{events:?}");
    assert_eq!(job_state(&store, &job), pb::JobState::Running);

    mock.set_job_status("hrl-job-1-learner", json!({"active": 0, "succeeded": 1}));
    wait_for("SUCCEEDED", || {
        job_state(&store, &job) == pb::JobState::Succeeded
    });
    assert!(
        mock.state().objects.is_empty(),
        "{:?}",
        mock.state().objects.keys()
    );
}

/// The orchestrator stops on purpose (SIGTERM): `shutdown` deletes nothing, the job stays
/// RUNNING with an `interrupted` event carrying the reason, and its objects are left for
/// the next orchestrator to adopt.
#[test]
fn a_graceful_shutdown_leaves_the_jobs_objects_and_its_state_for_the_next_run() {
    let (mock, _data, store, job, launcher) = running_train_job(2);
    let deployment = format!("/apis/apps/v1/namespaces/{NAMESPACE}/deployments/hrl-job-1-actor");
    wait_for("every object created", || {
        mock.state().objects.contains_key(&deployment)
    });
    let before: Vec<String> = mock.state().objects.keys().cloned().collect();
    launcher.shutdown("stopping for the test");
    assert_eq!(job_state(&store, &job), pb::JobState::Running);
    let deletes: Vec<String> = mock
        .requests()
        .into_iter()
        .filter(|r| r.method == "DELETE")
        .map(|r| r.path)
        .collect();
    assert!(deletes.is_empty(), "{deletes:?}");
    let after: Vec<String> = mock.state().objects.keys().cloned().collect();
    assert_eq!(after, before);
    let interrupted: Vec<String> = store
        .events_after(&job, 0)
        .unwrap()
        .into_iter()
        .filter(|e| e.kind == "interrupted")
        .map(|e| e.message)
        .collect();
    assert_eq!(interrupted, ["stopping for the test"]);
}

#[test]
fn the_job_succeeds_when_the_learner_job_succeeds_and_fails_with_its_reason() {
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::in_memory().unwrap());
    let spec = pb::JobSpec {
        kind: Some(train_kind()),
    };
    let work_dir = |id: &str| data.path().join("jobs").join(id).display().to_string();
    let first = store.insert_job(&spec, work_dir).unwrap();
    let second = store.insert_job(&spec, work_dir).unwrap();
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    launcher.launch(&first, train_plan(1)).unwrap();
    launcher.launch(&second, train_plan(1)).unwrap();
    wait_for("both RUNNING", || {
        job_state(&store, &first) == pb::JobState::Running
            && job_state(&store, &second) == pb::JobState::Running
    });
    assert_eq!(job_state(&store, &first), pb::JobState::Running);

    mock.set_job_status("hrl-job-1-learner", json!({"active": 0, "succeeded": 1}));
    wait_for("SUCCEEDED", || {
        job_state(&store, &first) == pb::JobState::Succeeded
    });
    mock.set_job_status(
        "hrl-job-2-learner",
        json!({"failed": 4, "conditions": [{"type": "Failed", "status": "True",
               "reason": "BackoffLimitExceeded", "message": "Job has reached the specified backoff limit"}]}),
    );
    wait_for("FAILED", || {
        job_state(&store, &second) == pb::JobState::Failed
    });
    let reason = store.get_job(&second).unwrap().unwrap().reason;
    assert!(
        reason.contains("hrl-job-2-learner")
            && reason.contains("BackoffLimitExceeded")
            && reason.contains("backoff limit"),
        "{reason}"
    );
    let remaining: Vec<String> = mock.state().objects.keys().cloned().collect();
    assert!(
        remaining.is_empty(),
        "finished jobs leave no objects: {remaining:?}"
    );
}

#[test]
fn an_evaluate_job_runs_the_evaluator_job_and_records_the_result_lines_of_its_log() {
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let (store, job) = store_with_job(
        data.path(),
        pb::job_spec::Kind::Evaluate(pb::EvaluateJob::default()),
    );
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    launcher.launch(&job, eval_plan(data.path())).unwrap();
    assert!(matches!(
        launcher.scale(&job, 2),
        Err(LaunchError::NotScalable(_))
    ));
    wait_for("RUNNING", || {
        job_state(&store, &job) == pb::JobState::Running
    });
    let posts = posts(&mock);
    let kinds: Vec<&str> = posts
        .iter()
        .map(|(_, b)| b["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["NetworkPolicy", "Secret", "ConfigMap", "Job"]);
    let evaluator = &posts[3].1;
    let env = evaluator["spec"]["template"]["spec"]["containers"][0]["env"].to_string();
    // The evaluator makes no data-plane calls: no credential.
    assert!(
        !env.contains("HRL_JOB_TOKEN") && !env.contains("HRL_JOB_KEY"),
        "{env}"
    );
    assert_eq!(evaluator["metadata"]["name"], "hrl-job-1-evaluator");
    assert_labels(evaluator, &job, "evaluator");
    let eval_toml: toml::Table = posts[2].1["data"]["eval.toml"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(eval_toml["output"].as_str(), Some(EVAL_OUTPUT));
    assert_eq!(eval_toml["suite"].as_str(), Some("walker_speed"));

    let log = concat!(
        "hrl-eval evaluating walker_speed: dreamerv3 agent, 2 entries x 1 episodes\n",
        r#"{"level":"INFO","fields":{"message":"hrl-eval result is not at the line start"}}"#,
        "\n",
        r#"hrl-eval result {"task":"walker_speed","mode":"eval","params":{"v_target":0.0},"episode":0,"metrics":{"return":12.5}}"#,
        "\n",
        r#"hrl-eval result {"task":"walker_speed","mode":"eval","params":{"v_target":1.0},"episode":0,"metrics":{"return":30.0,"length":500}}"#,
        "\n",
        "hrl-eval done: episodes 2 entries 2 env_steps 1000 seconds 3.0 output /var/lib/hrl-eval/evaluation.jsonl\n",
    );
    let labels = json!({PART_OF_LABEL: "hrl", JOB_LABEL: job, COMPONENT_LABEL: "evaluator"});
    mock.add_pod(
        NAMESPACE,
        "hrl-job-1-evaluator-abcde",
        labels,
        "Succeeded",
        log,
    );
    mock.set_job_status("hrl-job-1-evaluator", json!({"succeeded": 1}));
    wait_for("SUCCEEDED", || {
        job_state(&store, &job) == pb::JobState::Succeeded
    });

    let rows: Vec<(f64, String, f64)> = store
        .evaluations(&job)
        .unwrap()
        .into_iter()
        .map(|r| (r.task.unwrap().params["v_target"], r.metric, r.value))
        .collect();
    assert_eq!(
        rows,
        [
            (0.0, "return".to_string(), 12.5),
            (1.0, "length".to_string(), 500.0),
            (1.0, "return".to_string(), 30.0),
        ]
    );
    let log_get = format!("/api/v1/namespaces/{NAMESPACE}/pods/hrl-job-1-evaluator-abcde/log");
    assert!(mock.requests().iter().any(|r| r.path == log_get));
}

/// The job's TLS certificate is signed by the job's CA for the names the pods dial (a live
/// handshake on loopback, by the replay Service's name), and `[kubernetes] tls = false`
/// leaves every config on plain HTTP/2.
#[test]
fn the_jobs_certificate_serves_under_its_service_names_and_tls_can_be_turned_off() {
    let data_dir = Path::new("/var/lib/hrl");
    let shape = RunShape::default();
    let job = "job-21";
    let render = |config: &KubernetesConfig| {
        let layout = JobLayout::in_cluster(
            &data_dir.join("jobs").join(job),
            job,
            cluster_wiring(job, config.tls),
        );
        let context = RenderContext {
            job,
            layout: &layout,
            config,
            shape: &shape,
            data_dir,
            key: &hrl_proto::credential::JobKey::generate(),
        };
        render_job(&context, &train_plan(1)).unwrap()
    };
    let objects = render(&KubernetesConfig::default());
    let secret = objects.secret.string_data.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, item: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, &secret[item]).unwrap();
        path
    };
    let server = hrl_proto::tls::ServerTls {
        cert: write("cert.pem", "tls-cert.pem"),
        key: write("key.pem", "tls-key.pem"),
    };
    let ca = write("ca.pem", "tls-ca.pem");
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let port = listener.local_addr().unwrap().port();
    runtime.spawn(
        tonic::transport::Server::builder()
            .tls_config(server.config().unwrap())
            .unwrap()
            .add_service(hrl_proto::v1::health_server::HealthServer::new(
                crate::service::Health::serving(),
            ))
            .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
    );
    let check = |domain: &str| {
        let tls = hrl_proto::tls::ClientTls {
            ca: ca.clone(),
            domain: Some(domain.to_string()),
        };
        runtime.block_on(async {
            let channel =
                tonic::transport::Endpoint::from_shared(format!("https://127.0.0.1:{port}"))
                    .unwrap()
                    .tls_config(tls.config(domain).unwrap())
                    .unwrap()
                    .connect()
                    .await
                    .map_err(|e| format!("{e:?}"))?;
            hrl_proto::v1::health_client::HealthClient::new(channel)
                .check(hrl_proto::v1::HealthCheckRequest {})
                .await
                .map(drop)
                .map_err(|e| e.to_string())
        })
    };
    for name in [
        "hrl-job-21-replay",
        "hrl-job-21-learner",
        "hrl-job-21-replay.hrl.svc",
        "hrl-job-21-learner.hrl.svc.cluster.local",
    ] {
        check(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    assert!(check("hrl-job-22-replay").is_err(), "another job's name");

    let plain = render(&KubernetesConfig {
        tls: false,
        ..KubernetesConfig::default()
    });
    for (file, text) in plain.config_map.data.unwrap() {
        assert!(!text.contains("tls"), "{file}: {text}");
    }
}

#[test]
fn every_job_template_renders_to_a_valid_object_for_a_sample_plan() {
    let data_dir = Path::new("/var/lib/hrl");
    let config = KubernetesConfig::default();
    let shape = RunShape::default();
    for (plan, job) in [(train_plan(2), "job-12"), (eval_plan(data_dir), "job-13")] {
        let layout = JobLayout::in_cluster(
            &data_dir.join("jobs").join(job),
            job,
            cluster_wiring(job, true),
        );
        let context = RenderContext {
            job,
            layout: &layout,
            config: &config,
            shape: &shape,
            data_dir,
            key: &hrl_proto::credential::JobKey::generate(),
        };
        let objects = render_job(&context, &plan).unwrap();
        assert_eq!(
            objects.config_map.metadata.name.as_deref(),
            Some(format!("hrl-{job}-config").as_str())
        );
        for text in objects.config_map.data.as_ref().unwrap().values() {
            text.parse::<toml::Table>().unwrap();
        }
        if let JobPlan::Train(_) = plan {
            let (statefulset, service) = objects.replay.unwrap();
            let spec = statefulset.spec.unwrap();
            assert_eq!(spec.service_name.as_deref(), Some("hrl-job-12-replay"));
            assert_eq!(spec.volume_claim_templates.unwrap().len(), 1);
            assert_eq!(service.spec.unwrap().cluster_ip.as_deref(), Some("None"));
            let (learner, service) = objects.learner.unwrap();
            assert_eq!(learner.spec.unwrap().backoff_limit, Some(3));
            assert_eq!(service.spec.unwrap().ports.unwrap()[0].port, 50061);
            let actors = objects.actors.unwrap();
            assert_eq!(actors.spec.unwrap().replicas, Some(2));
        } else {
            let evaluator = objects.evaluator.unwrap();
            let pod = evaluator.spec.unwrap().template.spec.unwrap();
            assert_eq!(pod.containers[0].image.as_deref(), Some("hrl:latest"));
            assert_eq!(
                pod.containers[0].command.as_ref().unwrap()[..3],
                ["hrl-eval", "--config", "/etc/hrl/eval.toml"]
            );
        }
    }
    // A placeholder without a value is refused by name; nothing half-filled is sent.
    let values = BTreeMap::from([("JOB", "job-1".to_string())]);
    let e = fill("t.yaml", "name: ${JOB}-${COLOR}\n", &values).unwrap_err();
    assert!(e.to_string().contains("${COLOR}"), "{e}");
    assert_eq!(
        fill("t.yaml", "name: hrl-${JOB}", &values).unwrap(),
        "name: hrl-job-1"
    );
}

/// The pod spec of every workload in `objects`, by component.
fn pod_specs(objects: &JobObjects) -> Vec<(&'static str, k8s_openapi::api::core::v1::PodSpec)> {
    let mut pods = Vec::new();
    if let Some((statefulset, _)) = &objects.replay {
        pods.push((
            "replay",
            statefulset.spec.clone().unwrap().template.spec.unwrap(),
        ));
    }
    if let Some((job, _)) = &objects.learner {
        pods.push(("learner", job.spec.clone().unwrap().template.spec.unwrap()));
    }
    if let Some(deployment) = &objects.actors {
        pods.push((
            "actor",
            deployment.spec.clone().unwrap().template.spec.unwrap(),
        ));
    }
    if let Some(job) = &objects.evaluator {
        pods.push((
            "evaluator",
            job.spec.clone().unwrap().template.spec.unwrap(),
        ));
    }
    pods
}

#[test]
fn every_job_pod_runs_least_privileged_with_resource_limits_and_sees_only_its_own_data() {
    let data_dir = Path::new("/var/lib/hrl");
    let mut config = KubernetesConfig::default();
    config.resources.actor = crate::config::PodResources {
        cpu_request: "500m".into(),
        memory_request: "768Mi".into(),
        cpu_limit: "1".into(),
        memory_limit: "2Gi".into(),
    };
    let shape = RunShape::default();
    let checkpoint = data_dir.join("jobs/job-1/learner/checkpoints/step-10.ckpt");
    let finetune = match train_plan(2) {
        JobPlan::Train(mut train) => {
            train.init_checkpoint = Some(checkpoint.clone());
            JobPlan::Train(train)
        }
        JobPlan::Evaluate(_) => unreachable!(),
    };
    let mut seen = Vec::new();
    for (plan, job) in [(finetune, "job-12"), (eval_plan(data_dir), "job-13")] {
        let layout = JobLayout::in_cluster(
            &data_dir.join("jobs").join(job),
            job,
            cluster_wiring(job, true),
        );
        let context = RenderContext {
            job,
            layout: &layout,
            config: &config,
            shape: &shape,
            data_dir,
            key: &hrl_proto::credential::JobKey::generate(),
        };
        let objects = render_job(&context, &plan).unwrap();
        let policy = objects.network_policy.spec.clone().unwrap();
        assert_eq!(
            policy.pod_selector.unwrap().match_labels.unwrap()[JOB_LABEL],
            job
        );
        for (component, pod) in pod_specs(&objects) {
            seen.push(component);
            let security = pod.security_context.clone().unwrap();
            assert_eq!(security.run_as_non_root, Some(true), "{component}");
            assert_eq!(security.run_as_user, Some(10001), "{component}");
            assert_eq!(
                security.seccomp_profile.unwrap().type_,
                "RuntimeDefault",
                "{component}"
            );
            assert!(
                pod.service_account_name.is_none(),
                "{component} needs no API access"
            );
            assert_eq!(
                pod.automount_service_account_token,
                Some(false),
                "{component}"
            );
            let tmp = pod
                .volumes
                .as_ref()
                .unwrap()
                .iter()
                .find(|v| v.name == "tmp");
            assert!(
                tmp.unwrap().empty_dir.is_some(),
                "{component}: /tmp is an emptyDir"
            );
            for container in &pod.containers {
                let c = container.security_context.clone().unwrap();
                assert_eq!(c.allow_privilege_escalation, Some(false), "{component}");
                assert_eq!(c.read_only_root_filesystem, Some(true), "{component}");
                assert_eq!(
                    c.capabilities.unwrap().drop.unwrap(),
                    ["ALL"],
                    "{component}"
                );
                let resources = container.resources.clone().unwrap();
                let (requests, limits) = (resources.requests.unwrap(), resources.limits.unwrap());
                for key in ["cpu", "memory"] {
                    assert!(
                        requests.contains_key(key) && limits.contains_key(key),
                        "{component}"
                    );
                }
                if component == "actor" {
                    assert_eq!(requests["cpu"].0, "500m");
                    assert_eq!(limits["memory"].0, "2Gi");
                }
                let mounts = container.volume_mounts.clone().unwrap();
                assert!(mounts
                    .iter()
                    .any(|m| m.name == "tmp" && m.mount_path == "/tmp"));
                let data: Vec<_> = mounts.iter().filter(|m| m.name == "data").collect();
                match component {
                    "learner" => {
                        // Its own run dir read-write, the FineTune checkpoint's dir read-only.
                        let subpaths: Vec<_> = data
                            .iter()
                            .map(|m| (m.sub_path.clone().unwrap(), m.read_only.unwrap_or(false)))
                            .collect();
                        assert_eq!(
                            subpaths,
                            [
                                ("jobs/job-12/learner".to_string(), false),
                                ("jobs/job-1/learner/checkpoints".to_string(), true)
                            ]
                        );
                        assert_eq!(
                            data[1].mount_path,
                            "/var/lib/hrl/jobs/job-1/learner/checkpoints"
                        );
                    }
                    "evaluator" => {
                        assert_eq!(data.len(), 1);
                        assert_eq!(
                            data[0].sub_path.as_deref(),
                            Some("jobs/job-1/learner/checkpoints")
                        );
                        assert_eq!(data[0].read_only, Some(true));
                    }
                    _ => assert!(data.is_empty(), "{component} mounts no data volume"),
                }
            }
        }
    }
    assert_eq!(seen, ["replay", "learner", "actor", "evaluator"]);

    // The orchestrator's own pod (deploy/k8s) runs the same way.
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/k8s/orchestrator-deployment.yaml"),
    )
    .unwrap();
    let deployment: Deployment = serde_saphyr::from_str(&text).unwrap();
    let pod = deployment.spec.unwrap().template.spec.unwrap();
    let security = pod.security_context.unwrap();
    assert_eq!(
        (security.run_as_non_root, security.run_as_user),
        (Some(true), Some(10001))
    );
    assert_eq!(security.seccomp_profile.unwrap().type_, "RuntimeDefault");
    let c = pod.containers[0].security_context.clone().unwrap();
    assert_eq!(
        (c.allow_privilege_escalation, c.read_only_root_filesystem),
        (Some(false), Some(true))
    );
    assert_eq!(c.capabilities.unwrap().drop.unwrap(), ["ALL"]);

    // A checkpoint outside the data directory cannot be mounted: refused, nothing rendered.
    let outside = JobPlan::Evaluate(EvalPlan {
        checkpoint: PathBuf::from("/etc/passwd"),
        ..match eval_plan(data_dir) {
            JobPlan::Evaluate(e) => e,
            JobPlan::Train(_) => unreachable!(),
        }
    });
    let layout = JobLayout::in_cluster(
        &data_dir.join("jobs/job-14"),
        "job-14",
        cluster_wiring("job-14", true),
    );
    let context = RenderContext {
        job: "job-14",
        layout: &layout,
        config: &config,
        shape: &shape,
        data_dir,
        key: &hrl_proto::credential::JobKey::generate(),
    };
    let e = render_job(&context, &outside).unwrap_err();
    assert!(
        e.to_string().contains("not inside the data directory"),
        "{e}"
    );
}

/// (API group, resource, verb) of a request the launcher made to the API server.
fn rbac_of(request: &Recorded) -> (String, String, String) {
    let parts: Vec<&str> = request.path.trim_start_matches('/').split('/').collect();
    let group = if parts[0] == "api" { "" } else { parts[1] };
    let at = parts.iter().position(|p| *p == "namespaces").unwrap();
    let (resource, name, sub) = (parts[at + 2], parts.get(at + 3), parts.get(at + 4));
    let resource = match sub {
        Some(sub) => format!("{resource}/{sub}"),
        None => resource.to_string(),
    };
    let verb = match (request.method.as_str(), name, sub) {
        ("POST", _, _) => "create",
        ("GET", Some(_), _) => "get",
        ("GET", None, _) if request.query.get("watch").is_some_and(|w| w == "true") => "watch",
        ("GET", None, _) => "list",
        ("PATCH", _, _) => "patch",
        ("PUT", _, _) => "update",
        ("DELETE", Some(_), _) => "delete",
        ("DELETE", None, _) => "deletecollection",
        (method, _, _) => panic!("unexpected {method} {}", request.path),
    };
    (group.to_string(), resource, verb.to_string())
}

#[test]
fn the_orchestrator_role_grants_exactly_the_calls_the_launcher_makes() {
    // Every call of a job's whole life: a Train job created, scaled and cancelled, an
    // Evaluate job created, its pod listed and its log read when it succeeded.
    let mock = Mock::default();
    let url = start_mock(mock.clone());
    let data = tempfile::tempdir().unwrap();
    let (store, job) = store_with_job(data.path(), train_kind());
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    launcher.launch(&job, train_plan(2)).unwrap();
    wait_for("RUNNING", || {
        job_state(&store, &job) == pb::JobState::Running
    });
    launcher.scale(&job, 3).unwrap();
    wait_for("the scale PATCH", || {
        mock.requests().iter().any(|r| r.method == "PATCH")
    });
    assert!(launcher.cancel(&job));
    wait_for("CANCELLED", || {
        job_state(&store, &job) == pb::JobState::Cancelled
    });
    launcher.shutdown("train part over");

    let (store, job) = store_with_job(
        data.path(),
        pb::job_spec::Kind::Evaluate(pb::EvaluateJob::default()),
    );
    let launcher = KubernetesLauncher::new(
        store.clone(),
        kube_config(&url),
        RunShape::default(),
        data.path().to_path_buf(),
    )
    .unwrap();
    launcher.launch(&job, eval_plan(data.path())).unwrap();
    wait_for("RUNNING", || {
        job_state(&store, &job) == pb::JobState::Running
    });
    let labels = json!({PART_OF_LABEL: "hrl", JOB_LABEL: job, COMPONENT_LABEL: "evaluator"});
    let log = concat!(
        r#"hrl-eval result {"task":"walker_speed","mode":"eval","params":{"v_target":0.0},"episode":0,"metrics":{"return":1.0}}"#,
        "\n",
    );
    mock.add_pod(
        NAMESPACE,
        &format!("hrl-{job}-evaluator-x"),
        labels,
        "Succeeded",
        log,
    );
    mock.set_job_status(&format!("hrl-{job}-evaluator"), json!({"succeeded": 1}));
    wait_for("SUCCEEDED", || {
        job_state(&store, &job) == pb::JobState::Succeeded
    });
    launcher.shutdown("test over");

    let called: std::collections::BTreeSet<_> = mock.requests().iter().map(rbac_of).collect();
    let rbac = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/k8s/rbac.yaml"),
    )
    .unwrap();
    let mut granted = std::collections::BTreeSet::new();
    for document in rbac.split("\n---\n") {
        let object: Value = serde_saphyr::from_str(document).unwrap();
        if object["kind"] != "Role" {
            continue;
        }
        for rule in object["rules"].as_array().unwrap() {
            for group in rule["apiGroups"].as_array().unwrap() {
                for resource in rule["resources"].as_array().unwrap() {
                    for verb in rule["verbs"].as_array().unwrap() {
                        granted.insert((
                            group.as_str().unwrap().to_string(),
                            resource.as_str().unwrap().to_string(),
                            verb.as_str().unwrap().to_string(),
                        ));
                    }
                }
            }
        }
    }
    let missing: Vec<_> = called.difference(&granted).collect();
    let unused: Vec<_> = granted.difference(&called).collect();
    assert!(
        missing.is_empty(),
        "calls the Role does not grant: {missing:?}"
    );
    assert!(unused.is_empty(), "grants no call needs: {unused:?}");
    assert!(!granted.iter().any(|(_, r, v)| r == "pods" && v == "create"));
}

#[test]
fn the_kustomize_base_renders_the_control_plane_objects() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/k8s");
    let output = std::process::Command::new("kubectl")
        .arg("kustomize")
        .arg(&dir)
        .output()
        .unwrap_or_else(|e| {
            panic!("this test needs kubectl (for `kubectl kustomize`) on PATH: {e}")
        });
    assert!(
        output.status.success(),
        "kubectl kustomize {}: {}",
        dir.display(),
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8(output.stdout).unwrap();
    let documents: Vec<Value> = serde_saphyr::from_multiple(&text).unwrap();
    let mut objects: Vec<(String, String)> = documents
        .iter()
        .map(|d| {
            let name = d["metadata"]["name"].as_str().unwrap();
            // The generated ConfigMap's name carries a content hash.
            let name = name
                .strip_prefix("hrl-orchestrator-config-")
                .map_or(name, |_| "hrl-orchestrator-config");
            (d["kind"].as_str().unwrap().to_string(), name.to_string())
        })
        .collect();
    objects.sort();
    let expected = [
        ("ConfigMap", "hrl-orchestrator-config"),
        ("Deployment", "hrl-orchestrator"),
        ("Namespace", "hrl"),
        ("PersistentVolumeClaim", "hrl-data"),
        ("Role", "hrl-orchestrator"),
        ("RoleBinding", "hrl-orchestrator"),
        ("Service", "hrl-orchestrator"),
        ("ServiceAccount", "hrl-orchestrator"),
    ];
    let expected: Vec<(String, String)> = expected
        .iter()
        .map(|(k, n)| (k.to_string(), n.to_string()))
        .collect();
    assert_eq!(objects, expected);
    for document in &documents {
        if document["kind"] != "Namespace" {
            assert_eq!(document["metadata"]["namespace"], "hrl", "{document}");
        }
        assert_eq!(document["metadata"]["labels"][PART_OF_LABEL], "hrl");
    }
    let find = |kind: &str| documents.iter().find(|d| d["kind"] == kind).unwrap();
    let deployment = find("Deployment");
    let pod = &deployment["spec"]["template"]["spec"];
    let container = &pod["containers"][0];
    assert_eq!(container["image"], "hrl:latest");
    assert_eq!(
        container["command"],
        json!([
            "hrl-orchestrator",
            "--config",
            "/etc/hrl/orchestrator.toml",
            "--log-format",
            "json"
        ])
    );
    assert_eq!(container["env"][0]["name"], "HRL_TOKEN");
    assert!(container["env"][0]["valueFrom"]["secretKeyRef"]["name"].is_string());
    assert_eq!(pod["serviceAccountName"], "hrl-orchestrator");
    let config_map = find("ConfigMap");
    assert_eq!(
        pod["volumes"][0]["configMap"]["name"], config_map["metadata"]["name"],
        "the Deployment mounts the generated ConfigMap"
    );
    assert_eq!(find("Service")["spec"]["ports"][0]["port"], 50070);
    let text = config_map["data"]["orchestrator.toml"].as_str().unwrap();
    let config = crate::config::OrchestratorConfig::from_toml_str(text).unwrap();
    assert_eq!(config.launcher, crate::config::LauncherKind::Kubernetes);
    assert_eq!(config.kubernetes.namespace, "hrl");
    let rules = &find("Role")["rules"];
    let granted: Vec<&str> = rules
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r["resources"].as_array().unwrap())
        .map(|r| r.as_str().unwrap())
        .collect();
    for resource in [
        "jobs",
        "deployments",
        "statefulsets",
        "services",
        "configmaps",
        "pods",
        "pods/log",
    ] {
        assert!(
            granted.contains(&resource),
            "Role lacks {resource}: {rules}"
        );
    }
}
