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
//! - **Actor identity** comes from the credential, never from a number the client picks: an
//!   actor token is either the job's shared one (`hrl1.actor.<mac>`, what a Kubernetes actor
//!   Deployment's pods all get), which may only register, watch the weights and read stats,
//!   or one **bound to an actor id** (`hrl1.actor-<id>.<mac over the id>`,
//!   [`JobKey::actor_token`]). The local launcher mints a bound token per actor; replay mints
//!   one for an actor that registers with the shared token (its Register RPC assigns the id).
//!   Replay's Insert and LastSequence take only a bound token, for its own id's chunks.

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

/// Who a verified token speaks for: a role, and for an actor token bound to an id, the id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Identity {
    pub role: Role,
    /// `Some` for a token bound to one actor id ([`JobKey::actor_token`]).
    pub actor_id: Option<u64>,
}

impl Identity {
    fn label(&self) -> String {
        match self.actor_id {
            Some(id) => format!("{}-{id}", self.role.name()),
            None => self.role.name().to_string(),
        }
    }

    fn mac_message(&self) -> String {
        match self.actor_id {
            Some(id) => format!("hrl/v1/role/{}/{id}", self.role.name()),
            None => format!("hrl/v1/role/{}", self.role.name()),
        }
    }

    /// Reads a token's role part (`actor`, `learner`, `actor-<id>`); `None` if it is none of
    /// these in canonical form (no sign, no leading zeros), so one identity has one spelling.
    fn parse(label: &str) -> Option<Identity> {
        if let Some(role) = Role::ALL.into_iter().find(|r| r.name() == label) {
            return Some(Identity {
                role,
                actor_id: None,
            });
        }
        let digits = label.strip_prefix("actor-")?;
        let id: u64 = digits.parse().ok()?;
        (id.to_string() == digits).then_some(Identity {
            role: Role::Actor,
            actor_id: Some(id),
        })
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

    /// The token of `role` in this job (for actors: the shared one, not bound to an id).
    pub fn token(&self, role: Role) -> String {
        self.token_for(Identity {
            role,
            actor_id: None,
        })
    }

    /// The token of actor `actor_id` in this job: replay admits it to Insert and
    /// LastSequence for that actor id only.
    pub fn actor_token(&self, actor_id: u64) -> String {
        self.token_for(Identity {
            role: Role::Actor,
            actor_id: Some(actor_id),
        })
    }

    fn token_for(&self, identity: Identity) -> String {
        format!(
            "{TOKEN_PREFIX}{}.{}",
            identity.label(),
            hex(&self.mac(&identity.mac_message()))
        )
    }

    /// Who `token` speaks for, if this key made it.
    pub fn verify(&self, token: &str) -> Result<Identity, Refusal> {
        let rest = token.strip_prefix(TOKEN_PREFIX).ok_or(Refusal::NotAToken)?;
        let (label, mac) = rest.split_once('.').ok_or(Refusal::NotAToken)?;
        let identity = Identity::parse(label).ok_or(Refusal::NotAToken)?;
        let mac = unhex(mac).ok_or(Refusal::NotAToken)?;
        let mut expected = HmacSha256::new_from_slice(&self.0).expect("HMAC takes any key length");
        expected.update(identity.mac_message().as_bytes());
        // verify_slice compares in constant time.
        expected.verify_slice(&mac).map_err(|_| Refusal::WrongJob)?;
        Ok(identity)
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

    /// Ok if `request` carries a token of this job for one of `roles`. With authentication
    /// off, every caller is admitted as `roles[0]` with no actor id.
    pub fn admit<T>(
        &self,
        request: &tonic::Request<T>,
        method: &str,
        roles: &[Role],
    ) -> Result<Identity, tonic::Status> {
        let Some(key) = &self.key else {
            return Ok(Identity {
                role: roles[0],
                actor_id: None,
            });
        };
        let refusal = match presented(request.metadata()) {
            None => Refusal::Missing,
            Some(token) => match key.verify(token) {
                Ok(identity) if roles.contains(&identity.role) => return Ok(identity),
                Ok(identity) => Refusal::WrongRole {
                    presented: identity.role,
                },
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

    /// [`Gate::admit`] for the calls that act as one actor (Insert, LastSequence): the actor
    /// id the token is bound to, or `None` when authentication is off (every id allowed). The
    /// job's shared actor token is refused here with PERMISSION_DENIED, pointing at Register.
    pub fn admit_actor<T>(
        &self,
        request: &tonic::Request<T>,
        method: &str,
    ) -> Result<Option<u64>, tonic::Status> {
        let identity = self.admit(request, method, &[Role::Actor])?;
        if self.is_open() {
            return Ok(None);
        }
        match identity.actor_id {
            Some(id) => Ok(Some(id)),
            None => Err(tonic::Status::permission_denied(format!(
                "{} {method}: the job's shared actor token does not name an actor; call \
                 Register with it for an actor id and that id's own token",
                self.component
            ))),
        }
    }

    /// The token of actor `actor_id` under this gate's key (`None` with authentication off):
    /// what replay's Register hands an actor it assigned an id to.
    pub fn mint_actor_token(&self, actor_id: u64) -> Option<String> {
        self.key.as_ref().map(|key| key.actor_token(actor_id))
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

    /// The token of actor `actor_id`: [`TOKEN_ENV`] if it holds a token bound to an id (the
    /// launcher's), else one derived from [`KEY_ENV`] if set (processes started by hand with
    /// the job key), else [`TOKEN_ENV`] as it is (the shared actor token, which replay
    /// refuses for Insert, saying so), else none.
    pub fn for_actor_from_env(actor_id: u64) -> Result<Credential, String> {
        let token = std::env::var(TOKEN_ENV)
            .ok()
            .map(|token| Credential::token(token.trim()));
        if let Some(bound) = token.as_ref().filter(|t| t.claimed_actor_id().is_some()) {
            return Ok(bound.clone());
        }
        if let Some(key) = JobKey::from_env()? {
            return Ok(Credential::token(&key.actor_token(actor_id)));
        }
        Ok(token.unwrap_or_default())
    }

    pub fn is_none(&self) -> bool {
        self.0.is_none()
    }

    /// The actor id this token says it is bound to, read without checking it (only a server
    /// with the job key can); `None` for no token or one not bound to an id.
    pub fn claimed_actor_id(&self) -> Option<u64> {
        let rest = self.0.as_deref()?.strip_prefix(TOKEN_PREFIX)?;
        Identity::parse(rest.split_once('.')?.0)?.actor_id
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
            assert_eq!(
                job.verify(&job.token(role)),
                Ok(Identity {
                    role,
                    actor_id: None
                })
            );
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
                .unwrap()
                .role,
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
            gate.admit(&sent, "Sample", &[Role::Learner]).unwrap().role,
            Role::Learner
        );
        assert!(Credential::none()
            .request(())
            .metadata()
            .get("authorization")
            .is_none());
    }

    #[test]
    fn a_bound_actor_token_names_its_id_and_cannot_be_moved_to_another() {
        let key = JobKey::generate();
        let seven = key.actor_token(7);
        assert!(seven.starts_with("hrl1.actor-7."), "{seven}");
        assert_eq!(
            key.verify(&seven),
            Ok(Identity {
                role: Role::Actor,
                actor_id: Some(7)
            })
        );
        assert_ne!(seven, key.actor_token(8));
        // Rewriting the id, or dropping it to get the shared token, breaks the MAC.
        for forged in [
            seven.replacen("actor-7", "actor-8", 1),
            seven.replacen("actor-7", "actor", 1),
            key.token(Role::Actor).replacen("actor", "actor-7", 1),
        ] {
            assert_eq!(key.verify(&forged), Err(Refusal::WrongJob), "{forged}");
        }
        // One spelling per id: no leading zeros, signs or other roles with ids.
        for junk in [
            "actor-07",
            "actor-+7",
            "actor-",
            "actor--1",
            "learner-7",
            "actor-18446744073709551616",
        ] {
            let token = seven.replacen("actor-7", junk, 1);
            assert_eq!(key.verify(&token), Err(Refusal::NotAToken), "{junk}");
        }
        assert_eq!(JobKey::generate().verify(&seven), Err(Refusal::WrongJob));
        assert_eq!(Credential::token(&seven).claimed_actor_id(), Some(7));
        assert_eq!(
            Credential::token(&key.token(Role::Actor)).claimed_actor_id(),
            None
        );
        assert_eq!(Credential::none().claimed_actor_id(), None);
    }

    #[test]
    fn only_a_bound_token_acts_as_an_actor_and_an_open_gate_admits_any_id() {
        let key = JobKey::generate();
        let gate = Gate::new(Some(key.clone()), "replay");
        let bearer = |token: String| request(Some(&format!("Bearer {token}")));
        assert_eq!(
            gate.admit_actor(&bearer(key.actor_token(3)), "Insert")
                .unwrap(),
            Some(3)
        );
        let shared = gate
            .admit_actor(&bearer(key.token(Role::Actor)), "Insert")
            .unwrap_err();
        assert_eq!(shared.code(), tonic::Code::PermissionDenied);
        assert!(
            shared
                .message()
                .starts_with("replay Insert: the job's shared actor token")
                && shared.message().contains("Register"),
            "{}",
            shared.message()
        );
        let learner = gate
            .admit_actor(&bearer(key.token(Role::Learner)), "LastSequence")
            .unwrap_err();
        assert_eq!(learner.code(), tonic::Code::PermissionDenied);
        // The shared token still passes the role check of Register, Stats and WatchParams.
        assert_eq!(
            gate.admit(&bearer(key.token(Role::Actor)), "Register", &[Role::Actor])
                .unwrap(),
            Identity {
                role: Role::Actor,
                actor_id: None
            }
        );
        assert_eq!(gate.mint_actor_token(9), Some(key.actor_token(9)));
        let open = Gate::new(None, "replay");
        assert_eq!(open.admit_actor(&request(None), "Insert").unwrap(), None);
        assert_eq!(open.mint_actor_token(9), None);
    }
}
