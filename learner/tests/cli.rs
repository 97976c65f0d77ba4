//! `hrl-learner` refuses bad configs with an error that names the problem, and changes
//! nothing on disk.

use std::process::Command;

fn run(config: &str) -> (bool, String, tempfile::TempDir) {
    run_with_key(
        config,
        Some(&hrl_proto::credential::JobKey::generate().to_hex()),
    )
}

fn run_with_key(config: &str, key: Option<&str>) -> (bool, String, tempfile::TempDir) {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("learner.toml");
    std::fs::write(
        &path,
        config.replace("RUN", &tmp.path().join("run").display().to_string()),
    )
    .unwrap();
    let mut command = Command::new(env!("CARGO_BIN_EXE_hrl-learner"));
    command
        .arg("--config")
        .arg(&path)
        .env_remove(hrl_proto::credential::KEY_ENV)
        .env_remove(hrl_proto::credential::TOKEN_ENV);
    if let Some(key) = key {
        command.env(hrl_proto::credential::KEY_ENV, key);
    }
    let out = command.output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        tmp,
    )
}

#[test]
fn unknown_field_bad_value_and_unknown_preset_are_named() {
    let (ok, err, tmp) = run("run_dir = \"RUN\"\n[replay]\ntabel = \"train\"");
    assert!(!ok);
    assert!(err.contains("tabel"), "{err}");
    assert!(
        !tmp.path().join("run").exists(),
        "nothing created on a bad config"
    );
    let (ok, err, _) = run("[checkpoint]\nevery_minutes = -1");
    assert!(!ok);
    assert!(err.contains("checkpoint.every_minutes"), "{err}");
    let (ok, err, _) = run("[agent]\npreset = \"tiny\"\noverrides = [\"rssm.detr=3\"]");
    assert!(!ok);
    assert!(err.contains("detr"), "{err}");
}

#[test]
fn a_missing_init_checkpoint_is_an_error_that_names_the_file() {
    let (ok, err, _) = run(
        "run_dir = \"RUN\"\ninit_checkpoint = \"/nonexistent/step-1.ckpt\"\n[agent]\noverrides = [\"action_size=6\"]\n[params]\nshm_service = \"\"",
    );
    assert!(!ok);
    assert!(err.contains("/nonexistent/step-1.ckpt"), "{err}");
}

#[test]
fn a_learner_that_authenticates_needs_the_job_key_and_names_where_it_comes_from() {
    let config =
        "run_dir = \"RUN\"\n[agent]\noverrides = [\"action_size=6\"]\n[params]\nshm_service = \"\"";
    let (ok, err, tmp) = run_with_key(config, None);
    assert!(!ok);
    assert!(
        err.contains("HRL_JOB_KEY") && err.contains("[params] authenticate = false"),
        "{err}"
    );
    assert!(
        !tmp.path().join("run").exists(),
        "nothing created without a key"
    );
    let (ok, err, _) = run_with_key(config, Some("not-a-key"));
    assert!(!ok);
    assert!(
        err.contains("HRL_JOB_KEY: a job key is 64 hex digits"),
        "{err}"
    );
}

/// `[params.tls]` naming a file that is not a certificate stops the learner at once, naming
/// the setting and the file, before it creates its run dir.
#[test]
fn a_tls_file_that_is_not_pem_is_named_and_nothing_is_created() {
    let key = hrl_proto::credential::JobKey::generate().to_hex();
    let config = "run_dir = \"RUN\"\n[agent]\noverrides = [\"action_size=6\"]\n[params]\n\
                  shm_service = \"\"\ntls = { cert = \"/dev/null\", key = \"/nonexistent.pem\" }";
    let (ok, err, tmp) = run_with_key(config, Some(&key));
    assert!(!ok);
    assert!(
        err.contains("[params.tls]") && err.contains("/dev/null") && err.contains("not a PEM file"),
        "{err}"
    );
    assert!(!tmp.path().join("run").exists(), "nothing created");
}
