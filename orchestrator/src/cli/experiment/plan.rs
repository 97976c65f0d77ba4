//! An experiment's jobs: each with a stable key (the same file plans the same keys, so a
//! rerun finds its jobs in `state.json`), its kind, agent, task, seed, budget, suite, freeze
//! mask and the job whose checkpoint it starts from. Train jobs come first, then the
//! evaluations, then the fine-tunings; a job's dependency always comes before it.

use hrl_agent::AgentKind;
use hrl_proto::v1 as pb;
use pb::job_spec::Kind;

use super::file::{task_label, Experiment, FreezeMask, NamedLayout, Policy};
use crate::catalog::TaskInfo;

/// The budgets a run uses: the file's own, or its `[smoke]` section's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Scale {
    /// The budgets, seeds and episodes the file states.
    Real,
    /// Every job of the file with `[smoke]`'s steps, episodes and seeds.
    Smoke,
}

impl Scale {
    pub fn name(self) -> &'static str {
        match self {
            Scale::Real => "real",
            Scale::Smoke => "smoke",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobKind {
    Train,
    Evaluate,
    Finetune,
}

impl JobKind {
    pub fn name(self) -> &'static str {
        match self {
            JobKind::Train => "train",
            JobKind::Evaluate => "evaluate",
            JobKind::Finetune => "finetune",
        }
    }
}

/// One job an experiment submits.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedJob {
    /// `train/<entry>/<agent>/seed<k>`, `eval/<entry>/<agent>/seed<k>/<suite>/<policy>`,
    /// `finetune/<entry>/<train entry>/<agent>/seed<k>/<mask>`.
    pub key: String,
    pub kind: JobKind,
    pub agent: AgentKind,
    /// The `[[train]]` or `[[finetune]]` entry it belongs to (an evaluation: its train
    /// entry's).
    pub entry: String,
    /// The task trained or fine-tuned on; for an evaluation, the task its checkpoint was
    /// trained on.
    pub task: &'static TaskInfo,
    pub seed: u64,
    /// Learner updates (Train: in all; FineTune: after the checkpoint).
    pub steps: Option<i64>,
    pub suite: Option<&'static TaskInfo>,
    pub episodes: Option<i32>,
    pub policy: Option<Policy>,
    pub freeze: Option<FreezeMask>,
    /// The key of the Train job whose final checkpoint it starts from.
    pub after: Option<String>,
    pub preset: String,
    pub overrides: Vec<String>,
    pub actors: i32,
    /// Evaluate: env seeds `eval_seed + episode`.
    pub eval_seed: u64,
    /// The custom layout sent with the job: of its task (Train, FineTune) or of its suite
    /// (Evaluate).
    pub layout: Option<NamedLayout>,
    /// `task` as tables show it: `point_smaze@corridor` with a custom layout (an
    /// evaluation: the layout its checkpoint was trained with).
    pub task_label: String,
    /// FineTune: the `[[train]]` entry whose checkpoint it starts from (one fine-tune entry
    /// may start from several, and tables and plots keep them apart). `None` otherwise.
    pub from: Option<String>,
    /// Env steps per agent step: its Train entry's agent config's (an `action_repeat`
    /// override, else the agent's default); an evaluation or fine-tuning acts at its
    /// checkpoint's.
    pub action_repeat: u32,
}

impl PlannedJob {
    /// The suite as tables show it (`point_smaze@corridor`); evaluations only.
    pub fn suite_label(&self) -> Option<String> {
        self.suite.map(|s| task_label(s, self.layout.as_ref()))
    }
}

impl PlannedJob {
    /// The JobService request of this job; Evaluate and FineTune need the checkpoint of
    /// their [`after`](Self::after) job.
    pub fn spec(&self, checkpoint: Option<&str>) -> pb::JobSpec {
        let checkpoint = checkpoint.unwrap_or_default().to_string();
        let kind = match self.kind {
            JobKind::Train => Kind::Train(pb::TrainJob {
                agent: self.agent.name().into(),
                task: self.task.name.into(),
                preset: self.preset.clone(),
                overrides: self.overrides.clone(),
                steps: self.steps.unwrap_or_default(),
                actors: self.actors,
                seed: self.seed,
                layout: self.layout.as_ref().map(|l| l.text.clone()),
            }),
            JobKind::Evaluate => Kind::Evaluate(pb::EvaluateJob {
                checkpoint,
                suite: self.suite.map_or("", |s| s.name).into(),
                episodes: self.episodes.unwrap_or(1),
                seed: self.eval_seed,
                policy: self.policy.map_or("sample", |p| p.name()).into(),
                layout: self.layout.as_ref().map(|l| l.text.clone()),
            }),
            JobKind::Finetune => Kind::Finetune(pb::FineTuneJob {
                checkpoint,
                task: self.task.name.into(),
                freeze: self.freeze.clone().map(|m| m.0).unwrap_or_default(),
                steps: self.steps.unwrap_or_default(),
                actors: self.actors,
                seed: self.seed,
                solve_return: None,
                layout: self.layout.as_ref().map(|l| l.text.clone()),
                overrides: self.overrides.clone(),
            }),
        };
        pb::JobSpec { kind: Some(kind) }
    }
}

/// The final checkpoint a Train job writes: `<work dir>/learner/checkpoints/step-N.ckpt`
/// with N its `steps` (the learner checkpoints at `max_updates` before it exits 0). A path
/// on the orchestrator's machine; `None` for any other job.
pub fn final_checkpoint(job: &pb::Job) -> Option<String> {
    match job.spec.as_ref()?.kind.as_ref()? {
        Kind::Train(train) if !job.work_dir.is_empty() => Some(format!(
            "{}/learner/checkpoints/step-{:010}.ckpt",
            job.work_dir.trim_end_matches('/'),
            train.steps
        )),
        _ => None,
    }
}

/// Every job of `experiment` at `scale`, trains first.
pub fn plan(experiment: &Experiment, scale: Scale) -> Vec<PlannedJob> {
    let smoke = (scale == Scale::Smoke).then_some(&experiment.smoke);
    let seeds_of = |seeds: u32| smoke.map_or(seeds, |m| seeds.min(m.seeds));
    let steps_of = |steps: i64| smoke.map_or(steps, |m| m.steps);
    let episodes_of = |episodes: i32| smoke.map_or(episodes, |m| m.episodes);
    let mut jobs = Vec::new();
    for train in &experiment.train {
        for &(agent, steps) in &train.agents {
            for seed in 0..seeds_of(train.seeds) {
                jobs.push(PlannedJob {
                    key: train_key(&train.name, agent, seed.into()),
                    kind: JobKind::Train,
                    agent,
                    entry: train.name.clone(),
                    task: train.task,
                    seed: seed.into(),
                    steps: Some(steps_of(steps)),
                    suite: None,
                    episodes: None,
                    policy: None,
                    freeze: None,
                    after: None,
                    preset: train.preset_of(agent).to_string(),
                    overrides: train.overrides_of(agent).to_vec(),
                    actors: train.actors,
                    eval_seed: 0,
                    layout: train.layout.clone(),
                    task_label: task_label(train.task, train.layout.as_ref()),
                    from: None,
                    action_repeat: crate::catalog::action_repeat(
                        agent,
                        train.preset_of(agent),
                        train.overrides_of(agent),
                    ),
                });
            }
        }
    }
    let trains: Vec<PlannedJob> = jobs.clone();
    for evaluate in &experiment.evaluate {
        for name in &evaluate.train {
            for from in of_entry(&trains, name) {
                for suite in &evaluate.suites {
                    jobs.push(PlannedJob {
                        key: format!(
                            "eval/{name}/{}/seed{}/{}/{}",
                            from.agent.name(),
                            from.seed,
                            task_label(suite, evaluate.layout.as_ref()),
                            evaluate.policy.name()
                        ),
                        kind: JobKind::Evaluate,
                        suite: Some(suite),
                        episodes: Some(episodes_of(evaluate.episodes)),
                        policy: Some(evaluate.policy),
                        after: Some(from.key.clone()),
                        eval_seed: evaluate.seed,
                        steps: None,
                        layout: evaluate.layout.clone(),
                        ..from.clone()
                    });
                }
            }
        }
    }
    for finetune in &experiment.finetune {
        for name in &finetune.train {
            for from in of_entry(&trains, name) {
                let Some(&(_, steps)) = finetune.agents.iter().find(|(a, _)| *a == from.agent)
                else {
                    continue;
                };
                for mask in &finetune.masks {
                    jobs.push(PlannedJob {
                        key: format!(
                            "finetune/{}/{name}/{}/seed{}/{mask}",
                            finetune.name,
                            from.agent.name(),
                            from.seed
                        ),
                        kind: JobKind::Finetune,
                        entry: finetune.name.clone(),
                        task: finetune.task,
                        steps: Some(steps_of(steps)),
                        freeze: Some(mask.clone()),
                        after: Some(from.key.clone()),
                        actors: finetune.actors,
                        overrides: finetune.overrides_of(from.agent).to_vec(),
                        layout: finetune.layout.clone(),
                        task_label: task_label(finetune.task, finetune.layout.as_ref()),
                        from: Some(name.clone()),
                        ..from.clone()
                    });
                }
            }
        }
    }
    jobs
}

/// The Train jobs of the `[[train]]` entry `name`.
fn of_entry<'a>(trains: &'a [PlannedJob], name: &'a str) -> impl Iterator<Item = &'a PlannedJob> {
    trains.iter().filter(move |t| t.entry == name)
}

pub fn train_key(entry: &str, agent: AgentKind, seed: u64) -> String {
    format!("train/{entry}/{}/seed{seed}", agent.name())
}

/// Repeated keys (two `[[evaluate]]` entries asking for the same suite, policy and
/// checkpoint): each is a problem of the file.
pub fn repeated_keys(jobs: &[PlannedJob]) -> Vec<String> {
    let mut seen = std::collections::BTreeSet::new();
    jobs.iter()
        .filter(|j| !seen.insert(j.key.as_str()))
        .map(|j| j.key.clone())
        .collect()
}

/// `hrl experiment plan`: one line per job.
pub fn plan_table(jobs: &[PlannedJob]) -> String {
    let header: Vec<String> = [
        "key", "kind", "agent", "task", "seed", "steps", "suite", "episodes", "policy", "freeze",
        "after",
    ]
    .map(String::from)
    .to_vec();
    let dash = || "-".to_string();
    let rows: Vec<Vec<String>> = jobs
        .iter()
        .map(|j| {
            vec![
                j.key.clone(),
                j.kind.name().into(),
                j.agent.name().into(),
                j.task_label.clone(),
                j.seed.to_string(),
                j.steps.map_or_else(dash, |s| s.to_string()),
                j.suite_label().unwrap_or_else(dash),
                j.episodes.map_or_else(dash, |e| e.to_string()),
                j.policy.map_or_else(dash, |p| p.name().to_string()),
                j.freeze.as_ref().map_or_else(dash, |m| m.to_string()),
                j.after.clone().unwrap_or_else(dash),
            ]
        })
        .collect();
    crate::cli::table::render(&[], &header, &rows, header.len())
}

/// `N jobs: a train, b evaluate, c finetune`.
pub fn plan_summary(jobs: &[PlannedJob]) -> String {
    let count = |kind| jobs.iter().filter(|j| j.kind == kind).count();
    format!(
        "{} jobs: {} train, {} evaluate, {} finetune",
        jobs.len(),
        count(JobKind::Train),
        count(JobKind::Evaluate),
        count(JobKind::Finetune)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::experiment::file::{parse, tests::GOOD};

    fn good() -> Experiment {
        parse(std::path::Path::new("experiments/good.toml"), GOOD).unwrap()
    }

    #[test]
    fn trains_come_first_and_every_dependency_is_planned_before_its_job() {
        let jobs = plan(&good(), Scale::Real);
        let keys: Vec<&str> = jobs.iter().map(|j| j.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "train/box5/director/seed0",
                "train/box5/director/seed1",
                "train/box5/dreamerv3/seed0",
                "train/box5/dreamerv3/seed1",
                "eval/box5/director/seed0/ant_box9/sample",
                "eval/box5/director/seed0/ant_smaze/sample",
                "eval/box5/director/seed1/ant_box9/sample",
                "eval/box5/director/seed1/ant_smaze/sample",
                "eval/box5/dreamerv3/seed0/ant_box9/sample",
                "eval/box5/dreamerv3/seed0/ant_smaze/sample",
                "eval/box5/dreamerv3/seed1/ant_box9/sample",
                "eval/box5/dreamerv3/seed1/ant_smaze/sample",
                "finetune/smaze/box5/director/seed0/wm+manager",
                "finetune/smaze/box5/director/seed0/none",
                "finetune/smaze/box5/director/seed1/wm+manager",
                "finetune/smaze/box5/director/seed1/none",
            ]
        );
        for (i, job) in jobs.iter().enumerate() {
            if let Some(after) = &job.after {
                let from = keys.iter().position(|k| k == after).unwrap();
                assert!(from < i && jobs[from].kind == JobKind::Train, "{}", job.key);
                assert_eq!((jobs[from].agent, jobs[from].seed), (job.agent, job.seed));
            }
        }
        let budgets: Vec<Option<i64>> = jobs.iter().map(|j| j.steps).collect();
        assert_eq!(&budgets[..4], [Some(40), Some(40), Some(20), Some(20)]);
        assert_eq!(jobs[12].steps, Some(10));
        assert_eq!(jobs[4].episodes, Some(3));
        assert_eq!(repeated_keys(&jobs), Vec::<String>::new());
    }

    #[test]
    fn every_job_acts_at_its_train_entrys_action_repeat() {
        let defaults = plan(&good(), Scale::Real);
        let text = GOOD.replace(
            "preset = \"tiny\"\n",
            "preset = \"tiny\"\noverrides = { director = [\"action_repeat=4\"] }\n",
        );
        let repeat4 = plan(
            &parse(std::path::Path::new("experiments/r.toml"), &text).unwrap(),
            Scale::Real,
        );
        for (default, job) in defaults.iter().zip(&repeat4) {
            assert_eq!(default.key, job.key);
            let expected = match job.agent {
                AgentKind::Director => (1, 4),
                AgentKind::Dreamerv3 => (2, 2),
            };
            assert_eq!(
                (default.action_repeat, job.action_repeat),
                expected,
                "{}",
                job.key
            );
        }
        assert!(repeat4.iter().any(|j| j.kind == JobKind::Finetune));
    }

    #[test]
    fn smoke_scale_keeps_every_kind_of_job_with_few_updates_episodes_and_seeds() {
        let jobs = plan(&good(), Scale::Smoke);
        // One seed of each agent: 2 trains, 2 x 2 evaluations, 1 x 2 fine-tunings.
        assert_eq!(
            plan_summary(&jobs),
            "8 jobs: 2 train, 4 evaluate, 2 finetune"
        );
        assert!(jobs.iter().all(|j| j.seed == 0));
        for job in &jobs {
            match job.kind {
                JobKind::Evaluate => assert_eq!((job.steps, job.episodes), (None, Some(1))),
                _ => assert_eq!(job.steps, Some(4), "{}", job.key),
            }
        }
    }

    #[test]
    fn a_planned_job_becomes_the_request_the_service_validates() {
        let jobs = plan(&good(), Scale::Real);
        let train = pb::Job {
            id: "job-1".into(),
            spec: Some(jobs[0].spec(None)),
            work_dir: "/data/jobs/job-1".into(),
            ..Default::default()
        };
        assert!(crate::validate::validate(train.spec.as_ref()).is_ok());
        let checkpoint = final_checkpoint(&train).unwrap();
        assert_eq!(
            checkpoint,
            "/data/jobs/job-1/learner/checkpoints/step-0000000040.ckpt"
        );
        let Some(Kind::Evaluate(e)) = jobs[5].spec(Some(&checkpoint)).kind else {
            panic!("an evaluation")
        };
        assert_eq!(
            (e.checkpoint.as_str(), e.suite.as_str(), e.episodes, e.seed),
            (checkpoint.as_str(), "ant_smaze", 3, 0)
        );
        let Some(Kind::Finetune(f)) = jobs[12].spec(Some(&checkpoint)).kind else {
            panic!("a fine-tuning")
        };
        assert_eq!(
            (f.task.as_str(), f.freeze.clone(), f.steps, f.actors, f.seed),
            (
                "ant_smaze",
                vec!["wm".to_string(), "manager".into()],
                10,
                1,
                0
            )
        );
        assert_eq!(
            final_checkpoint(&pb::Job {
                spec: jobs[5].spec(None).into(),
                ..train
            }),
            None
        );
        let table = plan_table(&jobs[12..13]);
        let line: Vec<&str> = table.lines().nth(1).unwrap().split_whitespace().collect();
        assert_eq!(
            line,
            [
                "finetune/smaze/box5/director/seed0/wm+manager",
                "finetune",
                "director",
                "ant_smaze",
                "0",
                "10",
                "-",
                "-",
                "-",
                "wm+manager",
                "train/box5/director/seed0"
            ]
        );
    }
}
