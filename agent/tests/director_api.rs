//! The `Agent` API of Director with the tiny preset: freeze masks over `wm`, `manager`,
//! `vae` and `worker` in the combinations of the paper's fine-tuning table, checkpoint and
//! parameter-blob round trips, checkpoints of the other agent kind, and the manager's
//! decision cadence when acting.

mod common;

use common::api::{assert_unchanged, batch, changed, obs, snapshot, TempDir};
use hrl_agent::{build, Agent, AgentConfig, AgentError, CheckpointError, ConfigError, PolicyMode};
use tch::Tensor;

const COMPONENTS: [&str; 4] = ["wm", "manager", "vae", "worker"];

fn config(extra: &[&str]) -> AgentConfig {
    let mut overrides = vec![
        "agent=\"director\"",
        "action_size=2",
        "proprio_size=3",
        "seed=5",
    ];
    overrides.extend_from_slice(extra);
    AgentConfig::preset("tiny", &overrides).unwrap()
}

fn director(extra: &[&str]) -> Box<dyn Agent> {
    build(config(extra)).unwrap()
}

/// Trains 10 updates with `frozen` and checks that exactly those components (weights,
/// optimizer moments, statistics) are bit-identical and every other one changed.
fn check_freeze(frozen: &[&str]) {
    let dir = TempDir::new(&format!("director-freeze-{}", frozen.join("-")));
    let mut agent = director(&[]);
    agent.set_freeze_mask(frozen).unwrap();
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");
    for i in 0..10 {
        agent.train(&batch(2, 8, i)).unwrap();
    }
    let after = snapshot(agent.as_ref(), &dir, "after.ckpt");
    assert_eq!(agent.step(), 10);
    for component in COMPONENTS {
        let (params_changed, params_total) = changed(&before, &after, &format!("{component}/"));
        let (opt_changed, opt_total) = changed(&before, &after, &format!("opt/{component}/"));
        assert!(params_total > 0 && opt_total > 0, "{component}: no tensors");
        if frozen.contains(&component) {
            assert_eq!(
                (params_changed, opt_changed),
                (0, 0),
                "frozen {component} changed ({params_changed}/{params_total} tensors, {opt_changed}/{opt_total} moments)"
            );
        } else {
            assert!(
                params_changed * 2 > params_total && opt_changed * 2 > opt_total,
                "trained {component}: only {params_changed}/{params_total} tensors and {opt_changed}/{opt_total} moments changed"
            );
        }
    }
}

#[test]
fn frozen_world_model_alone_is_bit_identical_after_10_updates() {
    check_freeze(&["wm"]);
}

#[test]
fn frozen_manager_alone_is_bit_identical_after_10_updates() {
    check_freeze(&["manager"]);
}

#[test]
fn frozen_goal_vae_alone_is_bit_identical_after_10_updates() {
    check_freeze(&["vae"]);
}

#[test]
fn frozen_worker_alone_is_bit_identical_after_10_updates() {
    check_freeze(&["worker"]);
}

#[test]
fn frozen_wm_and_manager_are_bit_identical_while_vae_and_worker_finetune() {
    check_freeze(&["wm", "manager"]);
}

#[test]
fn frozen_wm_manager_and_vae_are_bit_identical_while_the_worker_finetunes() {
    check_freeze(&["wm", "manager", "vae"]);
}

#[test]
fn everything_frozen_is_bit_identical_after_10_updates() {
    check_freeze(&["wm", "manager", "vae", "worker"]);
}

#[test]
fn train_reports_every_components_losses_and_timings() {
    let mut agent = director(&[]);
    let metrics = agent.train(&batch(2, 8, 0)).unwrap();
    for key in [
        "model_loss",
        "vae_loss",
        "vae_kl",
        "vae_kl_weight",
        "vae_grad_norm",
        "imag_extrinsic_reward",
        "imag_exploration_reward",
        "worker_reward",
        "worker_actor_loss",
        "worker_critic_loss",
        "worker_actor_grad_norm",
        "manager_policy_loss",
        "manager_entropy",
        "manager_entropy_weight",
        "manager_extrinsic_critic_loss",
        "manager_exploration_critic_loss",
        "manager_policy_grad_norm",
        "manager_advantage_std",
        "manager_extrinsic_advantage_std",
        "manager_exploration_advantage",
        "worker_advantage_std",
        "post_classes_used",
        "time_world_model_ms",
        "time_goal_vae_ms",
        "time_imagination_ms",
        "time_manager_ms",
        "time_worker_ms",
    ] {
        assert!(
            metrics.get(key).is_some_and(|v| v.is_finite()),
            "{key} missing or not finite: {metrics:?}"
        );
    }
    // The goal code starts near uniform: KL far below 10 nats, so its weight falls from 1.
    assert!(metrics["vae_kl"] < 9.0, "{metrics:?}");
    assert!((metrics["vae_kl_weight"] - 1.0 / 1.1).abs() < 1e-6);
    // The manager starts near uniform too: entropy above the 0.5 target, weight falls.
    assert!(metrics["manager_entropy"] > 0.9);
    assert!((metrics["manager_entropy_weight"] - 1.0 / 1.1).abs() < 1e-6);
    // The worker's reward is a cosine_max: in [-1, 1].
    assert!(metrics["worker_reward"].abs() <= 1.0);
}

#[test]
fn resume_from_checkpoint_gives_the_same_next_losses_as_the_uninterrupted_run() {
    let dir = TempDir::new("director-resume");
    let path = dir.path("resume.ckpt");
    let mut run = director(&[]);
    for i in 0..3 {
        run.train(&batch(2, 8, i)).unwrap();
    }
    run.save(&path).unwrap();
    let saved = snapshot(run.as_ref(), &dir, "saved.ckpt");
    let next = run.train(&batch(2, 8, 3)).unwrap();
    let after = run.train(&batch(2, 8, 4)).unwrap();

    let mut resumed = build(config(&["seed=99"])).unwrap();
    resumed.load(&path).unwrap();
    assert_eq!(resumed.step(), 3);
    assert_eq!(resumed.config().seed, 5);
    assert_eq!(snapshot(resumed.as_ref(), &dir, "loaded.ckpt"), saved);
    let next2 = resumed.train(&batch(2, 8, 3)).unwrap();
    let after2 = resumed.train(&batch(2, 8, 4)).unwrap();
    for key in [
        "model_loss",
        "vae_loss",
        "vae_kl_weight",
        "worker_actor_loss",
        "worker_critic_loss",
        "manager_policy_loss",
        "manager_extrinsic_return",
        "manager_entropy_weight",
    ] {
        assert_eq!(next[key], next2[key], "{key} after resume");
        assert_eq!(after[key], after2[key], "{key} two updates after resume");
    }
    assert_eq!(
        snapshot(resumed.as_ref(), &dir, "a.ckpt"),
        snapshot(run.as_ref(), &dir, "b.ckpt")
    );
}

#[test]
fn flat_and_director_checkpoints_do_not_load_into_each_other() {
    let dir = TempDir::new("director-kind");
    let flat_path = dir.path("flat.ckpt");
    let director_path = dir.path("director.ckpt");
    let flat =
        build(AgentConfig::preset("tiny", &["action_size=2", "proprio_size=3"]).unwrap()).unwrap();
    flat.save(&flat_path).unwrap();
    let mut agent = director(&[]);
    agent.save(&director_path).unwrap();
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");

    let err = agent.load(&flat_path).unwrap_err();
    assert!(
        matches!(&err, AgentError::Checkpoint(CheckpointError::AgentKind { expected, found, .. })
            if expected == "director" && found == "dreamerv3"),
        "{err}"
    );
    assert!(
        err.to_string()
            .ends_with("holds a 'dreamerv3' agent; this agent is 'director'"),
        "{err}"
    );
    let mut flat = flat;
    let err = flat.load(&director_path).unwrap_err().to_string();
    assert!(
        err.ends_with("holds a 'director' agent; this agent is 'dreamerv3'"),
        "{err}"
    );
    let err = agent
        .load_params(&flat.params().unwrap())
        .unwrap_err()
        .to_string();
    assert!(err.contains("'dreamerv3'"), "{err}");

    // Another goal horizon has the same shapes and loads; another skill shape does not.
    director(&["director.goal_horizon=4"])
        .load(&director_path)
        .unwrap();
    let mut other = director(&["director.skill_classes=4"]);
    let err = other.load(&director_path).unwrap_err().to_string();
    assert!(
        err.contains("'vae/enc/out/weight' has shape [64, 64] there but [32, 64]"),
        "{err}"
    );

    // A truncated Director checkpoint is corrupt and changes nothing.
    let bytes = std::fs::read(&director_path).unwrap();
    let truncated = dir.path("truncated.ckpt");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(
        agent.load(&truncated),
        Err(AgentError::Checkpoint(CheckpointError::Corrupt { .. }))
    ));
    assert_unchanged(agent.as_ref(), &dir, &before, 0);
}

#[test]
fn params_blob_carries_the_acting_weights_of_the_hierarchy() {
    let mut learner = director(&[]);
    learner.train(&batch(2, 8, 0)).unwrap();
    let blob = learner.params().unwrap();
    let act = |agent: &dyn Agent| {
        let mut state = agent.initial_state(2);
        let mut actions = Vec::new();
        for step in 0..3 {
            actions.extend(
                agent
                    .policy(
                        &obs(2, step, (step == 0) as u8),
                        &mut state,
                        PolicyMode::Greedy,
                    )
                    .unwrap(),
            );
        }
        actions
    };
    let mut a = director(&["seed=77"]);
    a.load_params(&blob).unwrap();
    let mut b = director(&["seed=77"]);
    b.load_params(&blob).unwrap();
    assert_eq!(act(a.as_ref()), act(b.as_ref()));
    assert_ne!(act(a.as_ref()), act(director(&["seed=77"]).as_ref()));
}

/// Steps at which the goal in the policy state changed, over `steps` steps of 3 envs that
/// start an episode at `firsts`.
fn goal_changes(goal_horizon: usize, steps: u8, firsts: &[u8]) -> Vec<u8> {
    let agent = director(&[&format!("director.goal_horizon={goal_horizon}")]);
    let mut state = agent.initial_state(3);
    let mut previous = state.get("goal").unwrap().copy();
    let mut changes = Vec::new();
    let mut step_in_episode = 0;
    for step in 0..steps {
        let first = firsts.contains(&step) as u8;
        agent
            .policy(&obs(3, step, first), &mut state, PolicyMode::Sample)
            .unwrap();
        step_in_episode = if first == 1 { 1 } else { step_in_episode + 1 };
        let counter = Vec::<f32>::try_from(state.get("goal_step").unwrap()).unwrap();
        assert_eq!(
            counter, [step_in_episode as f32; 3],
            "goal_step after step {step}"
        );
        let goal = state.get("goal").unwrap();
        if !goal.equal(&previous) {
            // A new goal for every env at once.
            for env in 0..3 {
                assert!(
                    !goal.get(env).equal(&previous.get(env)),
                    "env {env} at {step}"
                );
            }
            changes.push(step);
        }
        previous = goal.copy();
    }
    assert_eq!(
        state.names(),
        ["deter", "stoch", "action", "goal", "goal_step"]
    );
    changes
}

#[test]
fn manager_picks_a_goal_only_at_multiples_of_the_goal_horizon_when_acting() {
    assert_eq!(goal_changes(3, 10, &[0]), [0, 3, 6, 9]);
    assert_eq!(goal_changes(1, 6, &[0]), [0, 1, 2, 3, 4, 5]);
    // A goal horizon longer than the episode: one decision per episode.
    assert_eq!(goal_changes(100, 12, &[0]), [0]);
    assert_eq!(goal_changes(100, 12, &[0, 7]), [0, 7]);
    // A new episode restarts the block: decisions at 0, 3, then 5 (is_first), 8.
    assert_eq!(goal_changes(3, 10, &[0, 5]), [0, 3, 5, 8]);
}

#[test]
fn goal_horizon_zero_is_a_clear_config_error() {
    let err = build(config(&["director.goal_horizon=0"])).err().unwrap();
    assert!(
        matches!(
            &err,
            AgentError::Config(ConfigError::BadValue {
                field: "director.goal_horizon",
                ..
            })
        ),
        "{err}"
    );
    assert!(
        err.to_string()
            .starts_with("config field 'director.goal_horizon' = 0 is invalid: must be >= 1"),
        "{err}"
    );
    // Unknown director fields are named.
    let err = AgentConfig::preset("tiny", &["director.goal_horizn=4"]).unwrap_err();
    assert!(err.to_string().contains("director.goal_horizn"), "{err}");
}

#[test]
fn task_conditioning_switch_reaches_the_directors_world_model() {
    // Two steps from the same observations but another reward on the first: the posterior
    // (and so the next deterministic state) differs only under task conditioning. Each run
    // is a fresh agent, so both draw the same acting noise.
    let deter_after = |conditioning: &str, reward: f32| {
        let agent = director(&[&format!("task_conditioning=\"{conditioning}\"")]);
        let mut state = agent.initial_state(1);
        let mut first = obs(1, 0, 1);
        first.reward = vec![reward];
        agent
            .policy(&first, &mut state, PolicyMode::Greedy)
            .unwrap();
        agent
            .policy(&obs(1, 1, 0), &mut state, PolicyMode::Greedy)
            .unwrap();
        state.get("deter").unwrap().copy()
    };
    let with: (Tensor, Tensor) = (deter_after("reward", 0.0), deter_after("reward", 3.0));
    assert!(
        !with.0.equal(&with.1),
        "reward did not reach the conditioned posterior"
    );
    let without = (deter_after("none", 0.0), deter_after("none", 3.0));
    assert!(
        without.0.equal(&without.1),
        "reward reached the unconditioned posterior"
    );
}

/// The goal and action of one `policy` call in `mode` of a fresh seed-9 agent on 4 envs.
fn first_goal_and_action(mode: PolicyMode) -> (Tensor, Vec<f32>) {
    let agent = director(&["seed=9"]);
    let mut state = agent.initial_state(4);
    let action = agent.policy(&obs(4, 0, 1), &mut state, mode).unwrap();
    (state.get("goal").unwrap().copy(), action)
}

#[test]
fn sampled_goal_greedy_action_samples_the_manager_and_takes_the_workers_mode() {
    let (sampled_goal, sampled_action) = first_goal_and_action(PolicyMode::Sample);
    let (greedy_goal, greedy_action) = first_goal_and_action(PolicyMode::Greedy);
    let (mixed_goal, mixed_action) = first_goal_and_action(PolicyMode::SampledGoalGreedyAction);
    // The same acting noise: the manager's sample is the one `Sample` draws.
    assert!(mixed_goal.equal(&sampled_goal));
    assert!(!mixed_goal.equal(&greedy_goal));
    // The worker's mode under the sampled goal: neither the sampled action nor the fully
    // greedy one (whose goal differs).
    assert_ne!(mixed_action, sampled_action);
    assert_ne!(mixed_action, greedy_action);
    let agent = director(&["seed=9"]);
    let mut state = agent.initial_state(4);
    agent
        .policy(
            &obs(4, 0, 1),
            &mut state,
            PolicyMode::SampledGoalGreedyAction,
        )
        .unwrap();
    assert_eq!(
        Vec::<f32>::try_from(state.get("action").unwrap().flatten(0, -1)).unwrap(),
        mixed_action
    );
}

#[test]
fn normalise_advantage_gives_the_first_updates_advantages_zero_mean_and_unit_std() {
    // The bias-corrected EMA of one update is that update's own mean and std.
    let metrics = director(&["director.normalise_advantage=true"])
        .train(&batch(2, 8, 0))
        .unwrap();
    for name in ["manager_advantage", "worker_advantage"] {
        let (mean, std) = (metrics[name], metrics[&format!("{name}_std")]);
        assert!(mean.abs() < 1e-4, "{name} mean {mean}");
        assert!((std - 1.0).abs() < 1e-3, "{name} std {std}");
    }
    // Without it the advantages keep their own scale.
    let plain = director(&["director.normalise_advantage=false"])
        .train(&batch(2, 8, 0))
        .unwrap();
    assert!(
        (plain["worker_advantage_std"] - 1.0).abs() > 1e-2,
        "{plain:?}"
    );
}

#[test]
fn adapted_worker_entropy_weight_starts_at_the_actor_bonus_and_moves_toward_the_target() {
    // A fresh actor's std sits near max_std (sigmoid(0 + 2) of the range): normalised
    // entropy ~0.9, above the 0.5 target, so the weight of the bonus falls by 1 + rate.
    let mut agent = director(&["director.adapt_worker_entropy=true", "actor.entropy=0.003"]);
    let first = agent.train(&batch(2, 8, 0)).unwrap();
    let normalised = first["worker_entropy_normalised"];
    assert!(normalised > 0.55 && normalised <= 1.0, "{normalised}");
    let weight = first["worker_entropy_weight"];
    assert!(
        (weight - 0.003 / 1.1).abs() < 1e-6,
        "one step down from 0.003: {weight}"
    );
    let second = agent.train(&batch(2, 8, 1)).unwrap();
    assert!(second["worker_entropy_weight"] < weight, "{second:?}");
    // Checkpointed: a reloaded agent goes on from the adapted weight.
    let dir = TempDir::new("adapt-worker-entropy");
    let path = dir.path("adapt.ckpt");
    agent.save(&path).unwrap();
    let mut reloaded = director(&["director.adapt_worker_entropy=true", "actor.entropy=0.003"]);
    reloaded.load(&path).unwrap();
    let a = agent.train(&batch(2, 8, 2)).unwrap();
    let b = reloaded.train(&batch(2, 8, 2)).unwrap();
    assert_eq!(a["worker_entropy_weight"], b["worker_entropy_weight"]);
    // Off (the default): no adapted weight is logged.
    let plain = director(&[]).train(&batch(2, 8, 0)).unwrap();
    assert!(!plain.contains_key("worker_entropy_weight"), "{plain:?}");
}

#[test]
fn goal_context_trains_and_acts_and_refuses_sequences_no_longer_than_the_goal_horizon() {
    let extra = ["director.goal_context=true", "director.goal_horizon=4"];
    let mut agent = director(&extra);
    let dir = TempDir::new("goal-context");
    let before = snapshot(agent.as_ref(), &dir, "before.ckpt");
    // Sequences of 4 steps hold no pair 4 steps apart: a clear error, nothing changed.
    let err = agent.train(&batch(2, 4, 0)).unwrap_err().to_string();
    assert!(
        err.contains("4 steps")
            && err.contains("director.goal_context")
            && err.contains("more than 4"),
        "{err}"
    );
    assert_unchanged(agent.as_ref(), &dir, &before, 0);
    let metrics = agent.train(&batch(2, 8, 0)).unwrap();
    assert!(
        metrics["vae_rec_loss"].is_finite() && metrics["vae_rec_loss"] > 0.0,
        "{metrics:?}"
    );
    assert!(
        metrics["imag_exploration_reward"].is_finite(),
        "{metrics:?}"
    );
    // The goal decoder reads the context: its input layer is wider than the skill code.
    let after = snapshot(agent.as_ref(), &dir, "after.ckpt");
    let (changed_vae, total_vae) = changed(&before, &after, "vae/");
    assert!(changed_vae * 2 > total_vae, "{changed_vae}/{total_vae}");
    let plain = snapshot(director(&[]).as_ref(), &dir, "plain.ckpt");
    // Tiny: 64 units, skill code 8 x 8, deter 64 (f32 bytes).
    assert_eq!(plain["vae/dec/h0/weight"].len(), 64 * 64 * 4);
    assert_eq!(after["vae/dec/h0/weight"].len(), 64 * (64 + 64) * 4);
    assert_eq!(after["vae/enc/h0/weight"].len(), 64 * (64 + 64) * 4);
    // Acting decodes the goal against the current state.
    let mut state = agent.initial_state(3);
    let action = agent
        .policy(&obs(3, 1, 1), &mut state, PolicyMode::Sample)
        .unwrap();
    assert_eq!(action.len(), 6);
    assert!(action.iter().all(|a| a.is_finite()));
}

#[test]
fn diagnostics_score_the_goal_and_leave_the_agents_actions_unchanged() {
    let names = hrl_agent::director::DIAGNOSTIC_NAMES;
    let mut plain = director(&["seed=9", "director.goal_horizon=3"]);
    let mut probed = director(&["seed=9", "director.goal_horizon=3"]);
    // A few identical updates, so that the reward head (zero at initialisation) tells
    // states apart.
    for salt in 0..3 {
        plain.train(&batch(2, 8, salt)).unwrap();
        probed.train(&batch(2, 8, salt)).unwrap();
    }
    let (mut a, mut b) = (plain.initial_state(3), probed.initial_state(3));
    let mut rows = Vec::new();
    for step in 0..7u8 {
        let o = obs(3, step, (step == 0) as u8);
        let x = plain.policy(&o, &mut a, PolicyMode::Sample).unwrap();
        let y = probed.policy(&o, &mut b, PolicyMode::Sample).unwrap();
        assert_eq!(x, y, "step {step}: diagnostics changed the acting draws");
        let maps = probed.diagnostics(&b, 32).unwrap();
        assert_eq!(maps.len(), 3);
        rows.push(maps);
    }
    for (step, maps) in rows.iter().enumerate() {
        for (env, m) in maps.iter().enumerate() {
            let keys: Vec<&str> = m.keys().map(String::as_str).collect();
            let mut want = names.to_vec();
            want.sort();
            assert_eq!(keys, want);
            assert!(m.values().all(|v| v.is_finite()), "{step}/{env}: {m:?}");
            let decided = if step % 3 == 0 { 1.0 } else { 0.0 };
            assert_eq!(m["decided"], decided, "step {step}");
            assert!(m["uniform_reward_max"] >= m["uniform_reward_mean"]);
            assert!(m["manager_reward_max"] >= m["manager_reward_mean"]);
            assert!(m["logp_reward_corr"].abs() <= 1.0 + 1e-6);
            assert!((0.0..=1.0 + 1e-6).contains(&m["manager_entropy"]));
            assert!(m["cosine_goal"].abs() <= 1.0 + 1e-6);
            // The goal is held between decisions, and so is its predicted reward.
            let block = step - step % 3;
            assert_eq!(
                m["reward_goal"], rows[block][env]["reward_goal"],
                "step {step} env {env}"
            );
        }
    }
    // A new goal at each decision, and the predicted rewards tell states apart.
    assert_ne!(rows[0][0]["reward_goal"], rows[3][0]["reward_goal"]);
    assert_ne!(rows[0][0]["reward_now"], rows[1][0]["reward_now"]);
    // The flat agent explains only the reward it predicts for the state.
    let mut flat =
        build(AgentConfig::preset("tiny", &["action_size=2", "proprio_size=3"]).unwrap()).unwrap();
    flat.train(&batch(2, 8, 0)).unwrap();
    let mut s = flat.initial_state(2);
    flat.policy(&obs(2, 0, 1), &mut s, PolicyMode::Sample)
        .unwrap();
    let maps = flat.diagnostics(&s, 8).unwrap();
    assert_eq!(maps.len(), 2);
    for m in &maps {
        assert_eq!(m.keys().collect::<Vec<_>>(), ["reward_now"]);
        assert!(
            m["reward_now"].is_finite() && m["reward_now"] != 0.0,
            "{m:?}"
        );
    }
}
