//! TLS for the data plane's gRPC (issue 15): optional, per server and per client.
//!
//! Why this exists: job tokens ([`crate::credential`]) say who may call, but over plain HTTP/2
//! anyone on the path reads every frame, chunk, batch and weight, and the token with them.
//! With TLS a server presents a certificate from its PEM files ([`ServerTls`]) and a client
//! accepts only a server whose certificate a given CA signed and that names the host it
//! dialled ([`ClientTls`]); nothing is sent in the clear.
//!
//! Where the certificates come from: anywhere an operator likes (cert-manager, a company CA),
//! or [`JobCertificates::generate`], which makes a fresh CA and one server certificate for a
//! job's server names, the way the orchestrator makes a fresh job key. The CA's key is not
//! kept: no other certificate can ever be signed by it.
//!
//! TLS here authenticates the server and encrypts; the client still proves who it is with its
//! job token (no client certificates).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tonic::transport::{Certificate, ClientTlsConfig, Identity, ServerTlsConfig};

/// A gRPC server's certificate chain and private key, as PEM files.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerTls {
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl ServerTls {
    /// The tonic server configuration, or an error naming the file that could not be read.
    pub fn config(&self) -> Result<ServerTlsConfig, String> {
        let cert = read_pem(&self.cert, "certificate", "CERTIFICATE")?;
        let key = read_pem(&self.key, "private key", "PRIVATE KEY")?;
        Ok(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))
    }
}

/// What a gRPC client trusts: servers whose certificate the CA in `ca` (a PEM file) signed,
/// for the host the client dials, or for `domain` when it is set (an address by IP whose
/// certificate names a host).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClientTls {
    pub ca: PathBuf,
    #[serde(default)]
    pub domain: Option<String>,
}

impl ClientTls {
    /// The tonic client configuration for a server at `host`.
    pub fn config(&self, host: &str) -> Result<ClientTlsConfig, String> {
        let ca = read_pem(&self.ca, "CA certificate", "CERTIFICATE")?;
        Ok(ClientTlsConfig::new()
            .ca_certificate(Certificate::from_pem(ca))
            .domain_name(self.domain.clone().unwrap_or_else(|| host.to_string())))
    }
}

/// The scheme and host of a client's address ("host:port" or "scheme://host:port"): the
/// scheme is "https" with TLS, and the host is the name the certificate must carry.
pub fn client_uri(address: &str, tls: bool) -> (String, String) {
    let rest = address.split_once("://").map_or(address, |(_, rest)| rest);
    let host = match rest.rsplit_once(':') {
        Some((host, _port)) => host.trim_start_matches('[').trim_end_matches(']'),
        None => rest,
    };
    let scheme = if tls { "https" } else { "http" };
    (format!("{scheme}://{rest}"), host.to_string())
}

fn read_pem(path: &Path, what: &str, label: &str) -> Result<Vec<u8>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("TLS {what} {}: {e}", path.display()))?;
    let text = String::from_utf8_lossy(&bytes);
    if !(text.contains("-----BEGIN ") && text.contains(&format!("{label}-----"))) {
        return Err(format!(
            "TLS {what} {}: not a PEM file with a '-----BEGIN ...{label}-----' block",
            path.display()
        ));
    }
    Ok(bytes)
}

/// A fresh CA and one server certificate signed by it, as PEM text.
#[derive(Clone)]
pub struct JobCertificates {
    pub ca_pem: String,
    pub cert_pem: String,
    pub key_pem: String,
}

impl std::fmt::Debug for JobCertificates {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("JobCertificates(<key redacted>)")
    }
}

impl JobCertificates {
    /// A CA made for this call only (its key is dropped on return) and a server certificate
    /// for `names` (DNS names, or IP addresses written out), signed by it.
    pub fn generate(names: &[String]) -> Result<JobCertificates, String> {
        use rcgen::{
            BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
            KeyUsagePurpose,
        };
        let fail = |e: rcgen::Error| format!("cannot make the job's TLS certificates: {e}");
        if names.is_empty() {
            return Err("a server certificate needs at least one name".into());
        }
        let ca_key = KeyPair::generate().map_err(fail)?;
        let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(fail)?;
        ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        ca.distinguished_name
            .push(DnType::CommonName, "hrl job certificate authority");
        ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let ca_cert = ca.self_signed(&ca_key).map_err(fail)?;
        let key = KeyPair::generate().map_err(fail)?;
        let mut server = CertificateParams::new(names.to_vec()).map_err(fail)?;
        server
            .distinguished_name
            .push(DnType::CommonName, names[0].clone());
        server.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        server.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
        let cert = server.signed_by(&key, &ca_cert, &ca_key).map_err(fail)?;
        Ok(JobCertificates {
            ca_pem: ca_cert.pem(),
            cert_pem: cert.pem(),
            key_pem: key.serialize_pem(),
        })
    }

    /// Writes `ca.pem`, `cert.pem` and `key.pem` (mode 0600) into `dir`; returns the server's
    /// and a client's settings for them.
    pub fn write(&self, dir: &Path) -> std::io::Result<(ServerTls, ClientTls)> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        std::fs::create_dir_all(dir)?;
        for (name, text, mode) in [
            ("ca.pem", &self.ca_pem, 0o644),
            ("cert.pem", &self.cert_pem, 0o644),
            ("key.pem", &self.key_pem, 0o600),
        ] {
            let mut file = std::fs::OpenOptions::new()
                .create(true)
                .write(true)
                .truncate(true)
                .mode(mode)
                .open(dir.join(name))?;
            file.write_all(text.as_bytes())?;
        }
        Ok((
            ServerTls {
                cert: dir.join("cert.pem"),
                key: dir.join("key.pem"),
            },
            ClientTls {
                ca: dir.join("ca.pem"),
                domain: None,
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_uris_take_the_scheme_from_the_setting_and_the_host_from_the_address() {
        assert_eq!(
            client_uri("replay:50051", true),
            ("https://replay:50051".into(), "replay".into())
        );
        assert_eq!(
            client_uri("http://127.0.0.1:7", false),
            ("http://127.0.0.1:7".into(), "127.0.0.1".into())
        );
        assert_eq!(
            client_uri("[::1]:7", true),
            ("https://[::1]:7".into(), "::1".into())
        );
    }

    #[test]
    fn job_certificates_are_fresh_pem_and_files_that_are_not_pem_are_named() {
        let names = ["replay".to_string(), "127.0.0.1".to_string()];
        let a = JobCertificates::generate(&names).unwrap();
        let b = JobCertificates::generate(&names).unwrap();
        assert_ne!(a.ca_pem, b.ca_pem, "a fresh CA each time");
        assert!(a.ca_pem.starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(a.key_pem.contains("PRIVATE KEY-----"));
        assert!(!format!("{a:?}").contains("PRIVATE"));
        assert!(JobCertificates::generate(&[]).is_err());
        let dir = tempfile_dir();
        let (server, client) = a.write(&dir).unwrap();
        server.config().unwrap();
        client.config("replay").unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&server.key).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "the key is readable by its owner only");
        std::fs::write(&server.cert, "not a certificate").unwrap();
        let error = server.config().unwrap_err();
        assert!(
            error.contains("cert.pem") && error.contains("not a PEM file"),
            "{error}"
        );
        let missing = ClientTls {
            ca: dir.join("nope.pem"),
            domain: None,
        };
        assert!(missing.config("x").unwrap_err().contains("nope.pem"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir() -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "hrl-tls-test-{}-{}",
            std::process::id(),
            rand::random::<u64>()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
