//! The `Agent` API of the flat agent with the tiny preset: freeze masks, checkpoint resume,
//! parameter blobs, acting, and bad input that must leave the agent unchanged.

mod common;

use common::api::{assert_unchanged, batch, changed, obs, snapshot, TempDir};
use hrl_agent::{
    build, read_checkpoint_config, Agent, AgentConfig, AgentError, Batch, BatchError,
    CheckpointError, PolicyMode,
};

fn config(extra: &[&str]) -> AgentConfig {
    let mut overrides = vec!["action_size=2", "proprio_size=3", "seed=5"];
    overrides.extend_from_slice(extra);
    AgentConfig::preset("tiny", &overrides).unwrap()
}

fn agent(extra: &[&str]) -> Box<dyn Agent> {
    build(config(extra)).unwrap()
}

#[test]
fn frozen_world_model_is_bit_identical_after_10_updates_while_actor_and_critic_change() {
    let dir = TempDir::new("freeze-wm");
    let mut agent = agent(&["freeze=[\"wm\"]"]);
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");
    for i in 0..10 {
        agent.train(&batch(2, 8, i)).unwrap();
    }
    let after = snapshot(agent.as_ref(), &dir, "after.ckpt");
    let (wm_changed, wm_total) = changed(&before, &after, "wm/");
    assert_eq!(wm_changed, 0, "frozen wm tensors changed");
    assert!(wm_total > 20);
    assert_eq!(
        changed(&before, &after, "opt/wm/").0,
        0,
        "frozen wm optimizer state changed"
    );
    let (actor_changed, actor_total) = changed(&before, &after, "actor/");
    let (critic_changed, _) = changed(&before, &after, "critic/");
    assert!(
        actor_changed * 2 > actor_total,
        "actor: {actor_changed}/{actor_total} changed"
    );
    assert!(critic_changed > 0, "critic did not change");
}

#[test]
fn frozen_actor_and_critic_are_bit_identical_after_10_updates_while_the_world_model_changes() {
    let dir = TempDir::new("freeze-ac");
    let mut agent = agent(&[]);
    agent.set_freeze_mask(&["actor", "critic"]).unwrap();
    assert_eq!(
        agent.config().freeze,
        vec!["actor".to_string(), "critic".to_string()]
    );
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");
    let mut image_loss = Vec::new();
    let fixed = batch(2, 8, 0);
    for _ in 0..10 {
        let metrics = agent.train(&fixed).unwrap();
        assert!(
            !metrics.contains_key("actor_loss"),
            "a frozen actor computed a loss"
        );
        image_loss.push(metrics["image_loss"]);
    }
    let after = snapshot(agent.as_ref(), &dir, "after.ckpt");
    for prefix in [
        "actor/",
        "critic/",
        "slow_critic/",
        "opt/actor/",
        "opt/critic/",
    ] {
        assert_eq!(changed(&before, &after, prefix).0, 0, "{prefix} changed");
    }
    let (wm_changed, wm_total) = changed(&before, &after, "wm/");
    assert!(
        wm_changed * 2 > wm_total,
        "wm: {wm_changed}/{wm_total} changed"
    );
    // World-model-only updates on a fixed batch fit it.
    assert!(image_loss[9] < image_loss[0], "{image_loss:?}");
}

#[test]
fn unknown_freeze_component_is_an_error_and_keeps_the_mask() {
    let mut agent = agent(&["freeze=[\"critic\"]"]);
    let err = agent.set_freeze_mask(&["wm", "vae"]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "unknown component 'vae' in freeze mask; a dreamerv3 agent has: wm, actor, critic"
    );
    assert_eq!(agent.config().freeze, vec!["critic".to_string()]);
}

#[test]
fn resume_from_checkpoint_gives_the_same_next_losses_as_the_uninterrupted_run() {
    let dir = TempDir::new("resume");
    let path = dir.path("resume.ckpt");
    let mut run = agent(&[]);
    for i in 0..3 {
        run.train(&batch(2, 8, i)).unwrap();
    }
    run.save(&path).unwrap();
    let next = run.train(&batch(2, 8, 3)).unwrap();
    let after = run.train(&batch(2, 8, 4)).unwrap();

    // A fresh agent (another seed in its config: the checkpoint's RNG state wins).
    let mut resumed = build(config(&["seed=99"])).unwrap();
    resumed.load(&path).unwrap();
    assert_eq!(resumed.step(), 3);
    assert_eq!(resumed.config().seed, 5);
    let next2 = resumed.train(&batch(2, 8, 3)).unwrap();
    let after2 = resumed.train(&batch(2, 8, 4)).unwrap();
    for key in [
        "model_loss",
        "image_loss",
        "actor_loss",
        "critic_loss",
        "imag_return",
    ] {
        assert_eq!(next[key], next2[key], "{key} after resume");
        assert_eq!(after[key], after2[key], "{key} two updates after resume");
    }
    assert_eq!(read_checkpoint_config(&path).unwrap(), *run.config());
}

#[test]
fn noise_on_device_resumes_exactly_and_draws_other_values_than_the_host() {
    let dir = TempDir::new("device-noise");
    for (kind, ret, loss) in [
        ("dreamerv3", "imag_return", "actor_loss"),
        ("director", "worker_return", "worker_actor_loss"),
    ] {
        let agent_kind = format!("agent=\"{kind}\"");
        let on = [agent_kind.as_str(), "noise_on_device=true"];
        let path = dir.path(&format!("{kind}.ckpt"));
        let mut run = agent(&on);
        let mut host = agent(&[agent_kind.as_str()]);
        let first = run.train(&batch(2, 8, 0)).unwrap();
        let first_host = host.train(&batch(2, 8, 0)).unwrap();
        // Same weights and batch, other random numbers: the posterior samples differ, and so
        // does the imagined return.
        assert_ne!(first[ret], first_host[ret], "{kind}");
        run.train(&batch(2, 8, 1)).unwrap();
        run.save(&path).unwrap();
        let next = run.train(&batch(2, 8, 2)).unwrap();
        let after = run.train(&batch(2, 8, 3)).unwrap();
        let mut resumed = agent(&on);
        resumed.load(&path).unwrap();
        let next2 = resumed.train(&batch(2, 8, 2)).unwrap();
        let after2 = resumed.train(&batch(2, 8, 3)).unwrap();
        for key in ["model_loss", "image_loss", loss, ret] {
            assert!(next[key].is_finite(), "{kind} {key} = {}", next[key]);
            assert_eq!(next[key], next2[key], "{kind} {key} after resume");
            assert_eq!(
                after[key], after2[key],
                "{kind} {key} two updates after resume"
            );
        }
    }
}

#[test]
fn bad_batches_are_typed_errors_and_change_nothing() {
    let dir = TempDir::new("bad-batch");
    let mut agent = agent(&[]);
    agent.train(&batch(2, 8, 0)).unwrap();
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");

    let mut short = batch(2, 8, 1);
    short.image.truncate(100);
    let err = agent.train(&short).unwrap_err();
    assert!(
        matches!(
            err,
            AgentError::Batch(BatchError::Length { field: "image", .. })
        ),
        "{err}"
    );

    let mut nan = batch(2, 8, 1);
    nan.proprio[7] = f32::NAN;
    let err = agent.train(&nan).unwrap_err();
    assert!(
        matches!(
            err,
            AgentError::Batch(BatchError::NonFinite {
                field: "proprio",
                index: 7,
                ..
            })
        ),
        "{err}"
    );

    let other_actions = Batch::zeros(2, 8, 3, 4);
    other_actions.validate().unwrap();
    let err = agent.train(&other_actions).unwrap_err();
    assert_eq!(
        err.to_string(),
        "batch field 'action_size' is 4 but the agent was configured with 2"
    );

    let mut flag = batch(2, 8, 1);
    flag.is_first[3] = 255;
    let err = agent.train(&flag).unwrap_err();
    assert!(
        matches!(
            err,
            AgentError::Batch(BatchError::NotBinary {
                field: "is_first",
                ..
            })
        ),
        "{err}"
    );

    let mut empty = Batch::zeros(1, 1, 3, 2);
    empty.t = 0;
    assert!(matches!(
        agent.train(&empty),
        Err(AgentError::Batch(BatchError::Empty { field: "t" }))
    ));

    assert_unchanged(agent.as_ref(), &dir, &before, 1);
}

#[test]
fn checkpoint_of_another_preset_names_the_first_mismatched_tensor_and_both_shapes() {
    let dir = TempDir::new("other-preset");
    let path = dir.path("tiny.ckpt");
    agent(&[]).save(&path).unwrap();
    let small = AgentConfig::preset("small", &["action_size=2", "proprio_size=3"]).unwrap();
    let mut other = build(small).unwrap();
    let params_before = other.params().unwrap();
    let err = other.load(&path).unwrap_err();
    assert!(
        matches!(&err, AgentError::Checkpoint(CheckpointError::Shape { tensor, expected, found, .. })
            if tensor == "wm/enc/conv0/weight" && expected == &[32, 3, 4, 4] && found == &[8, 3, 4, 4]),
        "{err}"
    );
    assert!(
        err.to_string().contains("[8, 3, 4, 4]") && err.to_string().contains("[32, 3, 4, 4]"),
        "{err}"
    );
    assert_eq!(other.step(), 0);
    assert_eq!(other.params().unwrap().len(), params_before.len());

    // Same preset, other sizes: the first differing tensor in the agent's order.
    let mut narrower = agent(&["rssm.deter=32"]);
    let err = narrower.load(&path).unwrap_err().to_string();
    assert!(
        err.contains("'wm/rssm/initial' has shape [64] there but [32]"),
        "{err}"
    );
}

#[test]
fn truncated_or_corrupted_checkpoint_is_an_error_and_changes_nothing() {
    let dir = TempDir::new("corrupt");
    let source = dir.path("good.ckpt");
    let mut trained = agent(&[]);
    trained.train(&batch(2, 8, 0)).unwrap();
    trained.save(&source).unwrap();
    let good = std::fs::read(&source).unwrap();

    let mut target = agent(&[]);
    let before = snapshot(target.as_ref(), &dir, "before.ckpt");

    let truncated = dir.path("truncated.ckpt");
    std::fs::write(&truncated, &good[..good.len() * 2 / 3]).unwrap();
    let err = target.load(&truncated).unwrap_err();
    assert!(
        matches!(err, AgentError::Checkpoint(CheckpointError::Corrupt { .. })),
        "{err}"
    );

    let flipped = dir.path("flipped.ckpt");
    let mut bytes = good.clone();
    let at = bytes.len() - 1000;
    bytes[at] ^= 0x10;
    std::fs::write(&flipped, &bytes).unwrap();
    let err = target.load(&flipped).unwrap_err();
    assert!(err.to_string().contains("checksum"), "{err}");

    let garbage = dir.path("garbage.ckpt");
    std::fs::write(&garbage, b"not a checkpoint at all").unwrap();
    assert!(matches!(
        target.load(&garbage),
        Err(AgentError::Checkpoint(CheckpointError::Corrupt { .. }))
    ));

    let missing = dir.path("missing.ckpt");
    assert!(matches!(
        target.load(&missing),
        Err(AgentError::Checkpoint(CheckpointError::Io { .. }))
    ));

    // A parameter blob is not a checkpoint.
    let blob = dir.path("params.bin");
    std::fs::write(&blob, trained.params().unwrap()).unwrap();
    assert!(matches!(
        target.load(&blob),
        Err(AgentError::Checkpoint(CheckpointError::WrongFormat { .. }))
    ));

    assert_unchanged(target.as_ref(), &dir, &before, 0);
    target.load(&source).unwrap();
    assert_eq!(target.step(), 1);
}

#[test]
fn policy_returns_bounded_actions_and_is_first_resets_the_state() {
    let agent = agent(&[]);
    let mut state_a = agent.initial_state(3);
    let mut state_b = agent.initial_state(3);
    for mode in [PolicyMode::Sample, PolicyMode::Greedy] {
        let actions = agent.policy(&obs(3, 0, 1), &mut state_a, mode).unwrap();
        assert_eq!(actions.len(), 3 * 2);
        assert!(
            actions.iter().all(|a| (-1.0..=1.0).contains(a)),
            "{actions:?}"
        );
    }
    // Different histories ...
    for salt in 1..4 {
        agent
            .policy(&obs(3, salt, 0), &mut state_a, PolicyMode::Sample)
            .unwrap();
    }
    agent
        .policy(&obs(3, 9, 1), &mut state_b, PolicyMode::Sample)
        .unwrap();
    // ... then is_first: the deterministic state starts over from the initial state.
    agent
        .policy(&obs(3, 7, 1), &mut state_a, PolicyMode::Sample)
        .unwrap();
    agent
        .policy(&obs(3, 7, 1), &mut state_b, PolicyMode::Sample)
        .unwrap();
    assert!(state_a
        .get("deter")
        .unwrap()
        .equal(state_b.get("deter").unwrap()));
    assert_eq!(state_a.names(), ["deter", "stoch", "action"]);
}

#[test]
fn bad_observations_and_policy_states_are_typed_errors() {
    let agent = agent(&[]);
    let mut state = agent.initial_state(2);
    let mut short = obs(2, 0, 1);
    short.reward.pop();
    assert!(matches!(
        agent.policy(&short, &mut state, PolicyMode::Sample),
        Err(AgentError::Batch(BatchError::Length {
            field: "reward",
            ..
        }))
    ));
    let mut wrong_n = agent.initial_state(3);
    assert!(agent
        .policy(&obs(2, 0, 1), &mut wrong_n, PolicyMode::Sample)
        .is_err());
    let mut missing = hrl_agent::PolicyState::new(2);
    let err = agent
        .policy(&obs(2, 0, 1), &mut missing, PolicyMode::Sample)
        .unwrap_err();
    assert!(err.to_string().contains("'deter'"), "{err}");
}

#[test]
fn params_blob_carries_the_acting_weights_to_another_agent() {
    let mut learner = agent(&[]);
    learner.train(&batch(2, 8, 0)).unwrap();
    let blob = learner.params().unwrap();
    let mut actor = agent(&["seed=77"]);
    actor.load_params(&blob).unwrap();
    // Same acting weights: greedy actions from the same state and observation agree. The
    // posterior sample is the only randomness; give both the same acting stream position by
    // comparing two fresh agents' first calls.
    let mut fresh = agent(&["seed=77"]);
    fresh.load_params(&blob).unwrap();
    let (mut s1, mut s2) = (actor.initial_state(2), fresh.initial_state(2));
    let a1 = actor
        .policy(&obs(2, 3, 1), &mut s1, PolicyMode::Greedy)
        .unwrap();
    let a2 = fresh
        .policy(&obs(2, 3, 1), &mut s2, PolicyMode::Greedy)
        .unwrap();
    assert_eq!(a1, a2);
    let unloaded = agent(&["seed=77"]);
    let mut s3 = unloaded.initial_state(2);
    let a3 = unloaded
        .policy(&obs(2, 3, 1), &mut s3, PolicyMode::Greedy)
        .unwrap();
    assert_ne!(a1, a3, "the blob changed nothing");

    let mut narrower = agent(&["rssm.units=32"]);
    let err = narrower.load_params(&blob).unwrap_err().to_string();
    assert!(
        err.contains("parameter blob") && err.contains("wm/rssm/img_in/weight"),
        "{err}"
    );
    assert!(actor.load_params(&blob[..blob.len() / 2]).is_err());
}

#[test]
fn train_reports_losses_and_counts_updates() {
    let mut agent = agent(&[]);
    let metrics = agent.train(&batch(2, 8, 0)).unwrap();
    for key in [
        "image_loss",
        "proprio_loss",
        "reward_loss",
        "cont_loss",
        "dyn_loss",
        "rep_loss",
        "model_loss",
        "model_grad_norm",
        "actor_loss",
        "actor_grad_norm",
        "critic_loss",
        "critic_grad_norm",
        "policy_entropy",
        "imag_return",
        "return_scale",
    ] {
        assert!(
            metrics.get(key).is_some_and(|v| v.is_finite()),
            "{key} missing or not finite: {metrics:?}"
        );
    }
    assert_eq!(agent.step(), 1);
    // The critic and reward head start at zero output, the return scale at its floor.
    assert_eq!(metrics["return_scale"], 1.0);
}

#[test]
fn metrics_every_3_reads_the_scalars_once_per_3_updates_as_their_means() {
    // Two agents of one seed on the same batches train identically (metrics are not
    // inputs); one reads its scalars every update, the other every third.
    let mut every_update = agent(&[]);
    let mut every_third = agent(&["metrics_every=3"]);
    let mut per_update = Vec::new();
    for i in 0..6usize {
        let b = batch(2, 8, i as u32);
        per_update.push(every_update.train(&b).unwrap());
        let m = every_third.train(&b).unwrap();
        if (i + 1) % 3 != 0 {
            // Between reads only the host's phase times come back.
            assert!(
                m.keys().all(|k| k.starts_with("time_")),
                "update {}: {:?}",
                i + 1,
                m.keys().collect::<Vec<_>>()
            );
            assert!(m.contains_key("time_world_model_ms"));
            continue;
        }
        let window = &per_update[i - 2..=i];
        for key in [
            "model_loss",
            "image_loss",
            "model_grad_norm",
            "actor_loss",
            "critic_grad_norm",
            "return_scale",
        ] {
            let mean = window.iter().map(|w| w[key]).sum::<f64>() / 3.0;
            let got = m[key];
            assert!(
                (got - mean).abs() <= 1e-5 * mean.abs().max(1.0),
                "update {}: {key} = {got}, the mean of its window is {mean}",
                i + 1
            );
        }
        let scalars = |m: &hrl_agent::Metrics| {
            m.keys()
                .filter(|k| !k.starts_with("time_"))
                .cloned()
                .collect::<Vec<_>>()
        };
        assert_eq!(scalars(&m), scalars(&per_update[i]));
    }
    // A window closed early (a run that ends between two reads): the means of the two
    // updates since the last read; then nothing is left to read.
    assert!(
        every_third.close_metric_window().is_empty(),
        "read at update 6"
    );
    for i in 6..8usize {
        let b = batch(2, 8, i as u32);
        per_update.push(every_update.train(&b).unwrap());
        every_third.train(&b).unwrap();
    }
    let closed = every_third.close_metric_window();
    for key in ["model_loss", "actor_loss", "model_grad_norm"] {
        let mean = (per_update[6][key] + per_update[7][key]) / 2.0;
        assert!(
            (closed[key] - mean).abs() <= 1e-5 * mean.abs().max(1.0),
            "{key} = {}, the mean of updates 7 and 8 is {mean}",
            closed[key]
        );
    }
    assert!(every_third.close_metric_window().is_empty());
    let bad = AgentConfig::preset("tiny", &["action_size=2", "metrics_every=0"])
        .unwrap()
        .validate()
        .unwrap_err()
        .to_string();
    assert!(bad.contains("metrics_every"), "{bad}");
}
