//! Per-job credentials of the data plane (issue 15): who may call replay and the learner.
//!
//! Why this exists: the orchestrator's bearer token guards the control plane, but replay's
//! Insert/Sample/Stats/LastSequence/Episodes and the learner's WatchParams used to take no
//! credentials at all, so anyone who could reach them (on Kubernetes: the whole pod network)
//! could insert chunks, read every stored frame or download the weights.
//!
//! The scheme:
//! - The orchestrator makes a fresh random **job key** for each job it launches
//!   ([`JobKey::generate`]) and keeps it only as long as the job runs (a local job: in memory;
//!   on Kubernetes: in the job's Secret). The user's bearer token never reaches a job's
//!   processes.
//! - The job's servers, replay and the learner, get the job key ([`KEY_ENV`]). Actors get
//!   only a **role token** derived from it ([`TOKEN_ENV`], [`Role::Actor`]); evaluators make
//!   no data-plane calls and get nothing. A role token is `hrl1.<role>.<hex HMAC-SHA256(key, role)>`:
//!   the servers recompute it, and a holder of one role's token cannot make another's.
//! - Calls carry `authorization: Bearer <role token>`; each method names the roles it admits
//!   ([`Gate::admit`]). Health needs none. A refused call never reaches the handler.
//! - Another job's token, a token of the wrong role, or none at all is refused with
//!   UNAUTHENTICATED / PERMISSION_DENIED, saying which.

use std::fmt;
use std::sync::Arc;

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// Environment variable that hands a job's servers (replay, learner) the job key, as hex.
pub const KEY_ENV: &str = "HRL_JOB_KEY";
/// Environment variable that hands a job's other processes their role token.
pub const TOKEN_ENV: &str = "HRL_JOB_TOKEN";

const TOKEN_PREFIX: &str = "hrl1.";

/// What a caller of the data plane is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// Sends chunks (Insert, LastSequence) and watches the weights (WatchParams).
    Actor,
    /// Samples batches and reads the finished episodes (Sample, Episodes).
    Learner,
}

impl Role {
    pub const ALL: [Role; 2] = [Role::Actor, Role::Learner];

    pub fn name(self) -> &'static str {
        match self {
            Role::Actor => "actor",
            Role::Learner => "learner",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A 32-byte secret: the orchestrator's own, or one job's.
#[derive(Clone, PartialEq, Eq)]
pub struct JobKey([u8; 32]);

impl fmt::Debug for JobKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("JobKey(<redacted>)")
    }
}

impl JobKey {
    /// A fresh key from the operating system's random source.
    pub fn generate() -> JobKey {
        use rand::RngCore;
        let mut bytes = [0u8; 32];
        rand::rngs::OsRng.fill_bytes(&mut bytes);
        JobKey(bytes)
    }

    /// The key as 64 lowercase hex digits.
    pub fn to_hex(&self) -> String {
        hex(&self.0)
    }

    /// Reads 64 hex digits (surrounding whitespace ignored).
    pub fn from_hex(text: &str) -> Result<JobKey, String> {
        let text = text.trim();
        let bytes = unhex(text)
            .filter(|b| b.len() == 32)
            .ok_or_else(|| format!("a job key is 64 hex digits; got {} characters", text.len()))?;
        let mut key = [0u8; 32];
        key.copy_from_slice(&bytes);
        Ok(JobKey(key))
    }

    /// [`KEY_ENV`] if it is set; an error if it is set but not a key.
    pub fn from_env() -> Result<Option<JobKey>, String> {
        match std::env::var(KEY_ENV) {
            Ok(text) => JobKey::from_hex(&text)
                .map(Some)
                .map_err(|e| format!("{KEY_ENV}: {e}")),
            Err(std::env::VarError::NotPresent) => Ok(None),
            Err(e) => Err(format!("{KEY_ENV}: {e}")),
        }
    }

    /// The token of `role` in this job.
    pub fn token(&self, role: Role) -> String {
        format!(
            "{TOKEN_PREFIX}{}.{}",
            role.name(),
            hex(&self.mac(&format!("hrl/v1/role/{}", role.name())))
        )
    }

    /// The role `token` was made for, if this key made it.
    pub fn verify(&self, token: &str) -> Result<Role, Refusal> {
        let rest = token.strip_prefix(TOKEN_PREFIX).ok_or(Refusal::NotAToken)?;
        let (role, mac) = rest.split_once('.').ok_or(Refusal::NotAToken)?;
        let role = Role::ALL
            .into_iter()
            .find(|r| r.name() == role)
            .ok_or(Refusal::NotAToken)?;
        let mac = unhex(mac).ok_or(Refusal::NotAToken)?;
        let mut expected = HmacSha256::new_from_slice(&self.0).expect("HMAC takes any key length");
        expected.update(format!("hrl/v1/role/{}", role.name()).as_bytes());
        // verify_slice compares in constant time.
        expected.verify_slice(&mac).map_err(|_| Refusal::WrongJob)?;
        Ok(role)
    }

    fn mac(&self, message: &str) -> [u8; 32] {
        let mut mac = HmacSha256::new_from_slice(&self.0).expect("HMAC takes any key length");
        mac.update(message.as_bytes());
        mac.finalize().into_bytes().into()
    }
}

/// Why a presented credential was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    Missing,
    NotAToken,
    WrongJob,
    WrongRole { presented: Role },
}

/// The check a data-plane server runs at the top of every method but Health.
#[derive(Clone, Debug)]
pub struct Gate {
    /// `None`: authentication switched off by the server's config (every caller admitted).
    key: Option<Arc<JobKey>>,
    component: &'static str,
}

impl Gate {
    pub fn new(key: Option<JobKey>, component: &'static str) -> Gate {
        Gate {
            key: key.map(Arc::new),
            component,
        }
    }

    pub fn is_open(&self) -> bool {
        self.key.is_none()
    }

    /// Ok if `request` carries a token of this job for one of `roles`.
    pub fn admit<T>(
        &self,
        request: &tonic::Request<T>,
        method: &str,
        roles: &[Role],
    ) -> Result<Role, tonic::Status> {
        let Some(key) = &self.key else {
            return Ok(roles[0]);
        };
        let refusal = match presented(request.metadata()) {
            None => Refusal::Missing,
            Some(token) => match key.verify(token) {
                Ok(role) if roles.contains(&role) => return Ok(role),
                Ok(role) => Refusal::WrongRole { presented: role },
                Err(refusal) => refusal,
            },
        };
        let allowed = roles
            .iter()
            .map(|r| r.name())
            .collect::<Vec<_>>()
            .join(" or ");
        let article = |role: Role| if role == Role::Actor { "an" } else { "a" };
        let component = self.component;
        Err(match refusal {
            Refusal::Missing => tonic::Status::unauthenticated(format!(
                "{component} {method}: missing 'authorization: Bearer <token>' metadata; a job's \
                 processes get their token in {TOKEN_ENV} (or derive it from {KEY_ENV})"
            )),
            Refusal::NotAToken => tonic::Status::unauthenticated(format!(
                "{component} {method}: the bearer value is not an hrl job token \
                 ('hrl1.<role>.<mac>')"
            )),
            Refusal::WrongJob => tonic::Status::unauthenticated(format!(
                "{component} {method}: the token was not made for this job"
            )),
            Refusal::WrongRole { presented } => tonic::Status::permission_denied(format!(
                "{component} {method}: {} {presented} token may not call this; it takes {} \
                 {allowed} token",
                article(presented),
                article(roles[0])
            )),
        })
    }
}

fn presented(metadata: &tonic::metadata::MetadataMap) -> Option<&str> {
    metadata
        .get("authorization")?
        .to_str()
        .ok()?
        .strip_prefix("Bearer ")
}

/// What a data-plane client sends: a role token, or nothing.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Credential(Option<Arc<str>>);

impl fmt::Debug for Credential {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.0 {
            Some(_) => f.write_str("Credential(<token>)"),
            None => f.write_str("Credential(none)"),
        }
    }
}

impl Credential {
    pub fn none() -> Credential {
        Credential(None)
    }

    pub fn token(token: &str) -> Credential {
        Credential(Some(token.into()))
    }

    /// The token of `role`: [`TOKEN_ENV`] if set, else derived from [`KEY_ENV`] if set, else
    /// none (a server that authenticates will then refuse, saying so).
    pub fn from_env(role: Role) -> Result<Credential, String> {
        if let Ok(token) = std::env::var(TOKEN_ENV) {
            return Ok(Credential::token(token.trim()));
        }
        Ok(match JobKey::from_env()? {
            Some(key) => Credential::token(&key.token(role)),
            None => Credential::none(),
        })
    }

    pub fn is_none(&self) -> bool {
        self.0.is_none()
    }

    /// `message` as a request that carries this credential.
    pub fn request<T>(&self, message: T) -> tonic::Request<T> {
        let mut request = tonic::Request::new(message);
        if let Some(token) = &self.0 {
            if let Ok(value) = format!("Bearer {token}").parse() {
                request.metadata_mut().insert("authorization", value);
            }
        }
        request
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(value: Option<&str>) -> tonic::Request<()> {
        let mut request = tonic::Request::new(());
        if let Some(value) = value {
            request
                .metadata_mut()
                .insert("authorization", value.parse().unwrap());
        }
        request
    }

    #[test]
    fn job_keys_are_fresh_and_round_trip_as_hex_without_showing_in_debug() {
        let a = JobKey::generate();
        assert_ne!(a, JobKey::generate(), "fresh keys differ");
        assert_eq!(JobKey::from_hex(&format!(" {}\n", a.to_hex())).unwrap(), a);
        assert_eq!(a.to_hex().len(), 64);
        for bad in ["", "abc", &"g".repeat(64), &"a".repeat(62)] {
            assert!(
                JobKey::from_hex(bad).unwrap_err().contains("64 hex digits"),
                "{bad}"
            );
        }
        assert!(!format!("{a:?}").contains(&a.to_hex()[..8]));
        assert!(!format!("{:?}", Credential::token(&a.token(Role::Actor))).contains("hrl1"));
    }

    #[test]
    fn a_token_verifies_only_under_its_own_job_key_and_names_its_role() {
        let (job, other) = (JobKey::generate(), JobKey::generate());
        for role in Role::ALL {
            assert_eq!(job.verify(&job.token(role)), Ok(role));
            assert_eq!(other.verify(&job.token(role)), Err(Refusal::WrongJob));
        }
        let actor = job.token(Role::Actor);
        // A holder of the actor token cannot turn it into the learner's.
        let forged = actor.replacen("actor", "learner", 1);
        assert_eq!(job.verify(&forged), Err(Refusal::WrongJob));
        for junk in [
            "",
            "hrl1.",
            "hrl1.actor",
            "hrl1.admin.00",
            "hrl1.actor.zz",
            "bearer",
        ] {
            assert_eq!(job.verify(junk), Err(Refusal::NotAToken), "{junk}");
        }
        let mut flipped = actor.clone().into_bytes();
        let last = flipped.len() - 1;
        flipped[last] = if flipped[last] == b'0' { b'1' } else { b'0' };
        assert_eq!(
            job.verify(std::str::from_utf8(&flipped).unwrap()),
            Err(Refusal::WrongJob)
        );
    }

    #[test]
    fn the_gate_admits_the_methods_roles_and_says_why_it_refuses() {
        let key = JobKey::generate();
        let gate = Gate::new(Some(key.clone()), "replay");
        let bearer = |role| format!("Bearer {}", key.token(role));
        let actor = bearer(Role::Actor);
        assert_eq!(
            gate.admit(&request(Some(&actor)), "Insert", &[Role::Actor])
                .unwrap(),
            Role::Actor
        );
        let status = gate
            .admit(&request(Some(&actor)), "Sample", &[Role::Learner])
            .unwrap_err();
        assert_eq!(status.code(), tonic::Code::PermissionDenied);
        assert!(
            status
                .message()
                .contains("an actor token may not call this; it takes a learner token"),
            "{}",
            status.message()
        );
        for (value, says) in [
            (None, "missing"),
            (Some("Bearer nonsense"), "not an hrl job token"),
            (
                Some(&*format!(
                    "Bearer {}",
                    JobKey::generate().token(Role::Actor)
                )),
                "not made for this job",
            ),
            (Some(&*key.token(Role::Actor)), "missing"),
        ] {
            let status = gate
                .admit(&request(value), "Insert", &[Role::Actor])
                .unwrap_err();
            assert_eq!(status.code(), tonic::Code::Unauthenticated, "{value:?}");
            assert!(
                status.message().contains(says),
                "{value:?}: {}",
                status.message()
            );
            assert!(
                status.message().starts_with("replay Insert"),
                "{}",
                status.message()
            );
        }
        let open = Gate::new(None, "replay");
        assert!(open.is_open());
        assert!(open.admit(&request(None), "Insert", &[Role::Actor]).is_ok());
        // What a client sends is what the gate reads.
        let sent = Credential::token(&key.token(Role::Learner)).request(());
        assert_eq!(
            gate.admit(&sent, "Sample", &[Role::Learner]).unwrap(),
            Role::Learner
        );
        assert!(Credential::none()
            .request(())
            .metadata()
            .get("authorization")
            .is_none());
    }
}
