//! Every file in `experiments/` parses and plans: a file added there is covered without
//! being named here. Each plan's jobs are requests the orchestrator accepts (Train jobs are
//! validated as the JobService validates them), and the smoke scale keeps every kind of job
//! with its budgets replaced.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use hrl_orchestrator::cli::experiment::{self, plan::JobKind, Scale};

fn experiment_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_experiment_file_parses_and_plans_valid_jobs_at_both_scales() {
    let files = experiment_files();
    let names: BTreeSet<String> = files
        .iter()
        .map(|f| f.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    for expected in [
        "walker_speed",
        "quadruped_speed",
        "table1_ant",
        "goal_horizon_ablation",
        "table2_smaze_finetune",
        "proxy_table1",
        "proxy_table2",
        "proxy_goal_horizon",
        "demo",
    ] {
        assert!(
            names.contains(expected),
            "experiments/{expected}.toml is missing"
        );
    }
    for file in &files {
        let experiment = experiment::open(file).unwrap_or_else(|e| panic!("{e}"));
        let real = experiment::plan::plan(&experiment, Scale::Real);
        let smoke = experiment::plan::plan(&experiment, Scale::Smoke);
        assert!(!real.is_empty(), "{}: no jobs", file.display());
        let mut seen = BTreeSet::new();
        for (i, job) in real.iter().enumerate() {
            assert!(
                seen.insert(job.key.clone()),
                "{}: {} twice",
                file.display(),
                job.key
            );
            if job.kind == JobKind::Train {
                let spec = job.spec(None);
                hrl_orchestrator::validate::validate(Some(&spec))
                    .unwrap_or_else(|e| panic!("{}: {}: {e}", file.display(), job.key));
                assert!(
                    real[..i].iter().all(|j| j.kind == JobKind::Train),
                    "{}: trains come first",
                    file.display()
                );
            } else {
                let after = job.after.as_ref().expect("starts from a checkpoint");
                assert!(
                    real[..i].iter().any(|j| &j.key == after),
                    "{}: {} before its dependency",
                    file.display(),
                    job.key
                );
            }
        }
        let kinds = |jobs: &[experiment::PlannedJob]| {
            jobs.iter().map(|j| j.kind.name()).collect::<BTreeSet<_>>()
        };
        assert_eq!(kinds(&smoke), kinds(&real), "{}", file.display());
        for job in &smoke {
            match job.kind {
                JobKind::Evaluate => {
                    assert_eq!(job.episodes, Some(experiment.smoke.episodes), "{}", job.key)
                }
                _ => assert_eq!(job.steps, Some(experiment.smoke.steps), "{}", job.key),
            }
            assert!(u64::from(experiment.smoke.seeds) > job.seed, "{}", job.key);
        }
    }
}

#[test]
fn the_table_files_plan_the_jobs_of_the_study() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let count = |file: &str, kind: JobKind| {
        let experiment = experiment::open(&dir.join(file)).unwrap();
        experiment::plan::plan(&experiment, Scale::Real)
            .iter()
            .filter(|j| j.kind == kind)
            .count()
    };
    // 2 agents x 3 seeds on point_box5, each evaluated on 3 suites.
    assert_eq!(count("proxy_table1.toml", JobKind::Train), 6);
    assert_eq!(count("proxy_table1.toml", JobKind::Evaluate), 18);
    // Director x 3 seeds pretrained, 2 agents x 3 seeds from scratch; 5 masks x 3 seeds.
    for file in ["table2_smaze_finetune.toml", "proxy_table2.toml"] {
        assert_eq!(count(file, JobKind::Train), 9, "{file}");
        assert_eq!(count(file, JobKind::Finetune), 15, "{file}");
    }
    // 4 goal horizons x 3 seeds, each on the 3 Table 1 suites.
    assert_eq!(count("goal_horizon_ablation.toml", JobKind::Evaluate), 36);
    let ablation = experiment::open(&dir.join("goal_horizon_ablation.toml")).unwrap();
    let horizons: Vec<&str> = ablation
        .train
        .iter()
        .map(|t| {
            t.overrides_of(hrl_agent::AgentKind::Director)
                .last()
                .unwrap()
                .as_str()
        })
        .collect();
    assert_eq!(
        horizons,
        [
            "director.goal_horizon=4",
            "director.goal_horizon=8",
            "director.goal_horizon=16",
            "director.goal_horizon=32"
        ]
    );
}

/// The proxy goal-horizon sweep's K = 8 entry is Director's default horizon, and its jobs
/// are the very requests of the proxy Table 2's pretraining, so that a sweep run with
/// `--reuse-from results/proxy_table2` takes those finished jobs; the other entries differ
/// from them only in their horizon.
#[test]
fn the_proxy_sweeps_default_horizon_is_table_2s_pretraining() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let trains = |file: &str| {
        let experiment = experiment::open(&dir.join(file)).unwrap();
        experiment::plan::plan(&experiment, Scale::Real)
            .into_iter()
            .filter(|j| j.kind == JobKind::Train)
            .map(|j| (j.key.clone(), j.spec(None)))
            .collect::<Vec<_>>()
    };
    let sweep = trains("proxy_goal_horizon.toml");
    let pretraining: Vec<_> = trains("proxy_table2.toml")
        .into_iter()
        .filter(|(key, _)| key.starts_with("train/box5/"))
        .map(|(_, spec)| spec)
        .collect();
    assert_eq!(pretraining.len(), 3);
    let k8: Vec<_> = sweep
        .iter()
        .filter(|(key, _)| key.starts_with("train/k8/"))
        .map(|(_, spec)| spec.clone())
        .collect();
    assert_eq!(k8, pretraining);
    let overrides = |spec: &hrl_proto::v1::JobSpec| match &spec.kind {
        Some(hrl_proto::v1::job_spec::Kind::Train(t)) => t.overrides.clone(),
        other => panic!("not a train job: {other:?}"),
    };
    let default = hrl_agent::AgentConfig::preset("tiny", &overrides(&k8[0])).unwrap();
    assert_eq!(default.director.goal_horizon, 8);
    for (key, spec) in &sweep {
        let k: usize = key
            .strip_prefix("train/k")
            .and_then(|rest| rest.split('/').next())
            .and_then(|k| k.parse().ok())
            .unwrap_or_else(|| panic!("{key}"));
        let config = hrl_agent::AgentConfig::preset("tiny", &overrides(spec)).unwrap();
        assert_eq!(config.director.goal_horizon, k, "{key}");
    }
}
