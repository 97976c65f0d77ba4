//! Connecting to the orchestrator with `authorization: Bearer <token>` on every call, and the
//! errors every `hrl` command shares.

use std::time::Duration;

use hrl_proto::v1::job_service_client::JobServiceClient;
use thiserror::Error;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use tonic::{Request, Status};

use crate::config::TOKEN_ENV;

/// How long connecting may take before `hrl` says the orchestrator is not there.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, Error)]
pub enum CliError {
    /// A call answered with a gRPC status; printed as `<CODE>: <message>`.
    #[error("{}: {}", code_name(.0.code()), .0.message())]
    Status(#[from] Status),
    #[error(
        "cannot connect to the orchestrator at {address}: {reason}; start one with `hrl up` \
         or pass --address (or set HRL_ADDRESS)"
    )]
    Connect { address: String, reason: String },
    #[error("no token: pass --token or set {TOKEN_ENV} (`hrl up` prints the one it made)")]
    NoToken,
    #[error("{0}")]
    Invalid(String),
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Plot(#[from] super::plot::PlotError),
}

/// The canonical gRPC name of `code` (`NOT_FOUND`, `INVALID_ARGUMENT`, ...).
pub fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match code {
        Ok => "OK",
        Cancelled => "CANCELLED",
        Unknown => "UNKNOWN",
        InvalidArgument => "INVALID_ARGUMENT",
        DeadlineExceeded => "DEADLINE_EXCEEDED",
        NotFound => "NOT_FOUND",
        AlreadyExists => "ALREADY_EXISTS",
        PermissionDenied => "PERMISSION_DENIED",
        ResourceExhausted => "RESOURCE_EXHAUSTED",
        FailedPrecondition => "FAILED_PRECONDITION",
        Aborted => "ABORTED",
        OutOfRange => "OUT_OF_RANGE",
        Unimplemented => "UNIMPLEMENTED",
        Internal => "INTERNAL",
        Unavailable => "UNAVAILABLE",
        DataLoss => "DATA_LOSS",
        Unauthenticated => "UNAUTHENTICATED",
    }
}

/// Adds `authorization: Bearer <token>` to every call.
#[derive(Clone)]
pub struct Bearer(MetadataValue<Ascii>);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        request
            .metadata_mut()
            .insert("authorization", self.0.clone());
        Ok(request)
    }
}

/// A JobService client that carries the token.
pub type Jobs = JobServiceClient<InterceptedService<Channel, Bearer>>;

/// `127.0.0.1:50070` becomes `http://127.0.0.1:50070`; an address with a scheme is kept.
pub fn with_scheme(address: &str) -> String {
    if address.contains("://") {
        address.to_string()
    } else {
        format!("http://{address}")
    }
}

/// Connects to `address`; a refused or timed-out connection names the address and `hrl up`.
pub async fn connect(address: &str, token: Option<&str>) -> Result<Jobs, CliError> {
    let token = token.filter(|t| !t.is_empty()).ok_or(CliError::NoToken)?;
    let bearer: MetadataValue<Ascii> = format!("Bearer {token}").parse().map_err(|_| {
        CliError::Invalid("the token has characters an HTTP header cannot carry".into())
    })?;
    let address = with_scheme(address);
    let connect_error = |reason: String| CliError::Connect {
        address: address.clone(),
        reason,
    };
    let channel = Channel::from_shared(address.clone())
        .map_err(|e| connect_error(format!("not a valid address ({e})")))?
        .connect_timeout(CONNECT_TIMEOUT)
        .connect()
        .await
        .map_err(|e| connect_error(source_chain(&e)))?;
    Ok(JobServiceClient::with_interceptor(channel, Bearer(bearer)))
}

/// `e` and its sources, `: `-separated (tonic's transport error alone says only
/// "transport error").
fn source_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(inner) = source {
        text.push_str(": ");
        text.push_str(&inner.to_string());
        source = inner.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_status_prints_as_its_canonical_code_and_message() {
        let e = CliError::from(Status::not_found("job_id: no job 'job-9'"));
        assert_eq!(e.to_string(), "NOT_FOUND: job_id: no job 'job-9'");
        let e = CliError::from(Status::invalid_argument("train.task: unknown task"));
        assert_eq!(e.to_string(), "INVALID_ARGUMENT: train.task: unknown task");
    }

    #[tokio::test]
    async fn a_refused_connection_names_the_address_and_hrl_up() {
        // A port nobody listens on: bind one, then free it.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let Err(e) = connect(&format!("127.0.0.1:{port}"), Some("t")).await else {
            panic!("nothing listens there")
        };
        let text = e.to_string();
        assert!(matches!(e, CliError::Connect { .. }), "{text}");
        assert!(text.contains(&format!("http://127.0.0.1:{port}")), "{text}");
        assert!(text.contains("hrl up"), "{text}");
        assert!(matches!(
            connect("127.0.0.1:1", None).await.err(),
            Some(CliError::NoToken)
        ));
    }
}
