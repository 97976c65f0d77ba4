//! `hrl-actor` refuses an agent whose shapes do not match the task, naming the field and the
//! value to use, before it connects to anything.

use std::process::Command;

#[test]
fn an_action_size_that_does_not_match_the_task_is_named_with_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("actor.toml");
    let config = format!(
        "actor_id = 1\nrun_dir = \"{}\"\n[envs]\ntask = \"walker_speed\"\n[agent]\noverrides = [\"action_size=4\"]\n",
        tmp.path().join("actor").display()
    );
    std::fs::write(&path, config).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hrl-actor"))
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("action_size = 4"), "{err}");
    assert!(err.contains("action_size=6"), "{err}");
}
