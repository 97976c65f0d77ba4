//! `hrl up`: a local orchestrator in the foreground. It writes `<data-dir>/hrl-up.toml` from
//! the orchestrator's defaults (plus `--listen` and `--data-dir`), starts `hrl-orchestrator`
//! from the directory of the `hrl` executable with the token in `HRL_TOKEN` (the one set, or
//! a fresh random one, printed as an `export` line; never written to the file), waits for its
//! `hrl-orchestrator listening on ADDR` line, prints the address, and runs until Ctrl-C or
//! SIGTERM, which it forwards as SIGTERM: the orchestrator then stops its jobs' processes and
//! leaves the jobs to resume at the next `hrl up` on the same data directory.
//!
//! The orchestrator runs in its own process group, so a terminal's Ctrl-C reaches only `hrl`,
//! and it gets SIGTERM if `hrl` dies (`PR_SET_PDEATHSIG`).

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use super::args::UpArgs;
use super::client::CliError;
use crate::config::{OrchestratorConfig, TOKEN_ENV};

/// The line `hrl-orchestrator` prints once it accepts calls.
const LISTENING: &str = "hrl-orchestrator listening on ";
/// The config `hrl up` writes into the data directory.
pub const CONFIG_NAME: &str = "hrl-up.toml";

/// The config text for `data_dir` and `listen`: every other value is the orchestrator's
/// default; the token is left empty (it travels in `HRL_TOKEN`). Checked like the
/// orchestrator checks it, so a bad `--listen` fails here.
pub fn config_text(data_dir: &Path, listen: &str) -> Result<String, CliError> {
    let config = OrchestratorConfig {
        listen: listen.to_string(),
        data_dir: data_dir.to_path_buf(),
        ..OrchestratorConfig::default()
    };
    let body = toml::to_string(&config)
        .map_err(|e| CliError::Invalid(format!("cannot write the config: {e}")))?;
    let text = format!(
        "# Written by `hrl up` from the orchestrator's defaults; rewritten on every `hrl up`.\n\
         # The token is passed in {TOKEN_ENV}, never written here.\n{body}"
    );
    OrchestratorConfig::from_toml_str(&text)
        .map_err(|e| CliError::Invalid(format!("hrl up: {e}")))?;
    Ok(text)
}

/// 128 random bits from the kernel, as 32 hex digits.
pub fn generate_token() -> Result<String, CliError> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .map_err(|source| CliError::Io {
            what: "reading",
            path: "/dev/urandom".into(),
            source,
        })?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// `hrl-orchestrator` next to the running `hrl`.
fn orchestrator_binary() -> Result<PathBuf, CliError> {
    let exe = std::env::current_exe().map_err(|source| CliError::Io {
        what: "finding",
        path: "the hrl executable".into(),
        source,
    })?;
    let binary = exe.with_file_name("hrl-orchestrator");
    if !binary.is_file() {
        return Err(CliError::Invalid(format!(
            "{} not found next to hrl; build it with `cargo build -p hrl-orchestrator --bins`",
            binary.display()
        )));
    }
    Ok(binary)
}

/// Runs the orchestrator until a signal or its exit; returns the exit code for `hrl`.
pub async fn up(args: &UpArgs, token: Option<String>) -> Result<u8, CliError> {
    let binary = orchestrator_binary()?;
    let io_error = |what: &'static str, path: &Path| {
        let path = path.to_path_buf();
        move |source| CliError::Io { what, path, source }
    };
    std::fs::create_dir_all(&args.data_dir).map_err(io_error("creating", &args.data_dir))?;
    let data_dir = args
        .data_dir
        .canonicalize()
        .map_err(io_error("resolving", &args.data_dir))?;
    let config_path = data_dir.join(CONFIG_NAME);
    std::fs::write(&config_path, config_text(&data_dir, &args.listen)?)
        .map_err(io_error("writing", &config_path))?;
    let (token, generated) = match token {
        Some(token) => (token, false),
        None => (generate_token()?, true),
    };

    let mut command = Command::new(&binary);
    command
        .arg("--config")
        .arg(&config_path)
        .env(TOKEN_ENV, &token)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .process_group(0);
    // SAFETY: prctl(PR_SET_PDEATHSIG) is async-signal-safe and touches no memory of the
    // parent; it is the only call made between fork and exec.
    unsafe {
        command.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = command.spawn().map_err(io_error("starting", &binary))?;
    let pid = child.id() as libc::pid_t;
    let stdout = child.stdout.take().expect("piped stdout");
    let (listening_tx, listening_rx) = tokio::sync::oneshot::channel::<String>();
    std::thread::spawn(move || {
        let mut listening_tx = Some(listening_tx);
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            match (line.strip_prefix(LISTENING), listening_tx.take()) {
                (Some(address), Some(tx)) => {
                    let _ = tx.send(address.trim().to_string());
                }
                (_, tx) => {
                    listening_tx = tx;
                    println!("{line}");
                }
            }
        }
    });
    let mut exited = tokio::task::spawn_blocking(move || child.wait());

    tokio::select! {
        address = listening_rx => {
            let Ok(address) = address else {
                let status = (&mut exited).await;
                return Err(CliError::Invalid(format!(
                    "hrl-orchestrator exited before it listened ({}); see its log above",
                    describe(status)
                )));
            };
            let mut out = std::io::stdout().lock();
            let _ = writeln!(
                out,
                "hrl-orchestrator listening on {address} (data in {}; Ctrl-C stops it)",
                data_dir.display()
            );
            let _ = writeln!(out, "export HRL_ADDRESS=http://{address}");
            if generated {
                let _ = writeln!(out, "export {TOKEN_ENV}={token}");
            }
            let _ = out.flush();
        }
        status = &mut exited => {
            return Err(CliError::Invalid(format!(
                "hrl-orchestrator exited before it listened ({}); see its log above",
                describe(status)
            )));
        }
    }

    tokio::select! {
        name = stop_signal() => {
            eprintln!(
                "hrl up: {name}: stopping the orchestrator; its unfinished jobs resume at the next `hrl up` on this data directory"
            );
            // SAFETY: plain kill(2) of our own child, which is not reaped until `exited`.
            unsafe { libc::kill(pid, libc::SIGTERM) };
            let status = exited.await;
            Ok(exit_code(status))
        }
        status = &mut exited => {
            eprintln!("hrl up: hrl-orchestrator exited ({})", describe(status));
            Ok(2)
        }
    }
}

type Exit = Result<std::io::Result<std::process::ExitStatus>, tokio::task::JoinError>;

fn describe(status: Exit) -> String {
    match status {
        Ok(Ok(status)) => status.to_string(),
        Ok(Err(e)) => format!("cannot wait for it: {e}"),
        Err(e) => format!("cannot wait for it: {e}"),
    }
}

fn exit_code(status: Exit) -> u8 {
    match status {
        Ok(Ok(status)) if status.success() => 0,
        _ => 2,
    }
}

/// Completes on SIGINT or SIGTERM with the signal's name.
async fn stop_signal() -> &'static str {
    let Ok(mut signals) = hrl_proto::signals::StopSignals::install() else {
        return std::future::pending().await;
    };
    signals.recv().await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_is_the_defaults_with_listen_and_data_dir_and_no_token() {
        let text = config_text(Path::new("/srv/hrl-data"), "127.0.0.1:0").unwrap();
        let config = OrchestratorConfig::from_toml_str(&text).unwrap();
        assert_eq!(
            config,
            OrchestratorConfig {
                listen: "127.0.0.1:0".into(),
                data_dir: "/srv/hrl-data".into(),
                ..OrchestratorConfig::default()
            }
        );
        assert!(config.token.is_empty());
        let e = config_text(Path::new("/d"), "localhost").unwrap_err();
        assert!(e.to_string().contains("listen"), "{e}");
    }

    #[test]
    fn tokens_are_32_hex_digits_and_differ() {
        let (a, b) = (generate_token().unwrap(), generate_token().unwrap());
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()), "{a}");
        assert_ne!(a, b);
    }
}
