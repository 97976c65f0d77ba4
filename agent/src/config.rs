//! Agent configuration: one serde struct per module, presets as TOML data, dotted overrides.
//!
//! Every default is written once, in the `Default` impls below (the DreamerV3 values of the
//! 2023 reference, with the DMC sizes of the `small` preset). A preset file
//! (`agent/presets/*.toml`) and a user's TOML only list what differs. Parsing always starts
//! from `AgentConfig::default()` serialised to a TOML table and merges the given text into it,
//! so a partial table such as `[actor_opt] lr = 1e-4` keeps the other `actor_opt` defaults
//! (not those of some other optimizer), and a name that is not a field is an error naming it.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Which agent a config builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    /// Flat DreamerV3: world model + actor + critic.
    Dreamerv3,
    /// Hierarchical Director: world model + goal VAE + manager + worker (issue 4).
    Director,
}

impl AgentKind {
    pub fn name(self) -> &'static str {
        match self {
            AgentKind::Dreamerv3 => "dreamerv3",
            AgentKind::Director => "director",
        }
    }

    /// Env steps per agent step when a config leaves `action_repeat` at 0: DreamerV3 2,
    /// Director 1, as in the references' DMC configs (DESIGN.md section 5).
    pub fn default_action_repeat(self) -> u32 {
        match self {
            AgentKind::Dreamerv3 => 2,
            AgentKind::Director => 1,
        }
    }

    /// The component names a freeze mask of this agent may hold.
    pub fn components(self) -> &'static [&'static str] {
        match self {
            AgentKind::Dreamerv3 => &["wm", "actor", "critic"],
            AgentKind::Director => &["wm", "manager", "vae", "worker"],
        }
    }
}

/// Floating-point precision of an update's forward passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Everything in float32.
    #[default]
    Fp32,
    /// libtorch autocast in bfloat16 over the world model's and the policies' forward passes
    /// in `train`: matrix multiplications and convolutions in bfloat16; parameters, gradients,
    /// optimiser state, norms, softmaxes and losses in float32. Acting stays float32.
    Bf16,
}

/// Whether the reward received on arriving at a step is an input of the posterior (MELD).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskConditioning {
    /// `symlog(reward)` tiled `encoder.reward_repeats` times joins the image embedding.
    Reward,
    /// The world model sees only images (and proprio).
    None,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    pub agent: AgentKind,
    /// `"cpu"`, `"cuda"` or `"cuda:N"`.
    pub device: String,
    /// `"fp32"` (default) or `"bf16"` (autocast in `train`; see [`Precision`]).
    #[serde(default)]
    pub precision: Precision,
    /// Wait for the device at the end of each phase of `train` (world model, actor-critic;
    /// Director's goal autoencoder, imagination, worker, manager), so that the `time_*_ms`
    /// metrics are device times. Off (the default), an update on a GPU reads nothing back
    /// until its metrics are read, the host runs ahead, and those times are the host's.
    /// No effect on a CPU, whose operations finish before they return. The benchmark
    /// (`benches/train_step.rs`) turns it on.
    #[serde(default)]
    pub sync_timings: bool,
    /// Read the updates' scalar metrics (losses, norms, statistics) from the device every
    /// this many updates, as their means over those updates; the updates between return only
    /// the host's phase times, and on a GPU wait for nothing. 1 (the default): every update.
    /// The learner sets it to its `log_every`, the updates between two metric records.
    #[serde(default = "one")]
    pub metrics_every: u64,
    /// Compute each update's random numbers on the training device (a counter-based hash
    /// keyed by the update's ChaCha stream; `noise::Noise::on_device`) instead of drawing
    /// them on the host and copying them. Still a function of (seed, update index), so
    /// resume stays exact; a different sequence of values than the host draw. For a GPU;
    /// off (the default), because on a CPU the host draw is faster. Acting noise stays on
    /// the host (its actions are read back anyway).
    #[serde(default)]
    pub noise_on_device: bool,
    pub seed: u64,
    /// Env steps per agent step: the env applies each action this many times and sums the
    /// rewards (the actors' and the evaluator's `action_repeat`). 0 (the default, and what a
    /// checkpoint written before this field reads as): the agent's own,
    /// [`AgentKind::default_action_repeat`]. At most [`MAX_ACTION_REPEAT`]. Not
    /// fine-tunable: a checkpoint acts at the repeat it was trained with.
    #[serde(default)]
    pub action_repeat: u32,
    pub task_conditioning: TaskConditioning,
    /// Length of the proprio vector (0: images only).
    pub proprio_size: usize,
    /// Length of the continuous action vector in [-1, 1]; must be set from the environment.
    pub action_size: usize,
    /// Components whose parameters are excluded from every optimizer (see `FreezeMask`).
    pub freeze: Vec<String>,
    pub encoder: EncoderConfig,
    pub rssm: RssmConfig,
    pub decoder: DecoderConfig,
    pub reward_head: TwoHotHeadConfig,
    pub cont_head: MlpConfig,
    pub loss_scales: LossScales,
    pub kl: KlConfig,
    pub model_opt: OptimizerConfig,
    pub actor: ActorConfig,
    pub critic: CriticConfig,
    pub actor_opt: OptimizerConfig,
    pub critic_opt: OptimizerConfig,
    pub imagination: ImaginationConfig,
    pub return_norm: ReturnNormConfig,
    /// The hierarchy of the Director agent (unused by the flat agent).
    #[serde(default)]
    pub director: DirectorConfig,
}

/// CNN image encoder (4 stride-2 convs for 64x64) and MLP for symlog'd proprio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Channels of the first conv; stage i has `cnn_depth * 2^i`.
    pub cnn_depth: usize,
    pub mlp_layers: usize,
    pub mlp_units: usize,
    /// How many times `symlog(reward)` is tiled into the embedding (task conditioning).
    pub reward_repeats: usize,
}

/// Recurrent state-space model with a categorical stochastic state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RssmConfig {
    /// Size of the deterministic (GRU) state.
    pub deter: usize,
    /// Width of the hidden layers around the GRU.
    pub units: usize,
    /// Number of categorical latents.
    pub stoch: usize,
    /// Classes per categorical latent.
    pub classes: usize,
    /// Mixture weight of the uniform distribution in every categorical.
    pub unimix: f64,
    /// Actions are scaled so that no element exceeds this magnitude (0: off).
    pub action_clip: f64,
}

/// Transposed-CNN image decoder and MLP proprio decoder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecoderConfig {
    pub cnn_depth: usize,
    pub mlp_layers: usize,
    pub mlp_units: usize,
}

/// An MLP head: `layers` hidden layers of `units` (LayerNorm + SiLU).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    pub layers: usize,
    pub units: usize,
}

/// An MLP head with a two-hot symlog output over `bins` bins in [-20, 20].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TwoHotHeadConfig {
    pub layers: usize,
    pub units: usize,
    pub bins: usize,
}

/// Weights of the world-model loss terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossScales {
    pub image: f64,
    pub proprio: f64,
    pub reward: f64,
    pub cont: f64,
    /// `dyn = max(free_nats, KL(sg(post) || prior))`.
    pub dynamics: f64,
    /// `rep = max(free_nats, KL(post || sg(prior)))`.
    pub representation: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KlConfig {
    /// Free bits, applied to each KL term after summing over the latents.
    pub free_nats: f64,
}

/// Adam with global-norm gradient clipping (applied before Adam, as in the reference).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizerConfig {
    pub lr: f64,
    pub eps: f64,
    /// Global gradient norm above which gradients are rescaled (0: off).
    pub clip: f64,
    pub beta1: f64,
    pub beta2: f64,
}

/// The flat policy: bounded continuous actions from `Normal(tanh(mean), std)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorConfig {
    pub layers: usize,
    pub units: usize,
    /// `std = (max_std - min_std) * sigmoid(raw + 2) + min_std`.
    pub min_std: f64,
    pub max_std: f64,
    /// Entropy bonus (on normalised returns).
    pub entropy: f64,
}

/// The two-hot critic and its slow EMA copy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticConfig {
    pub layers: usize,
    pub units: usize,
    pub bins: usize,
    /// EMA fraction of the slow critic per update.
    pub slow_fraction: f64,
    /// The slow critic moves every `slow_period` updates.
    pub slow_period: u64,
    /// Weight of the regulariser pulling the critic toward the slow critic's mean.
    pub slow_regularizer: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImaginationConfig {
    /// Imagined steps after each start state.
    pub horizon: usize,
    /// Per-step discount (the reference's `1 - 1/333`, rounded).
    pub discount: f64,
    /// Lambda of the lambda-returns.
    pub lambda: f64,
}

/// Return normalisation by an EMA of the percentile range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReturnNormConfig {
    pub decay: f64,
    pub low_percentile: f64,
    pub high_percentile: f64,
    /// Returns are divided by `max(min_range, high - low)`.
    pub min_range: f64,
}

/// A weight steered so that the mean of the term it weighs approaches `target`
/// (the reference's `AutoAdapt`, `impl: mult`): each update multiplies the weight by
/// `1 + rate` or divides it by `1 + rate` when the mean is outside
/// `[target / (1 + tolerance), target * (1 + tolerance)]`, then clips it to `[min, max]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutoAdaptConfig {
    pub target: f64,
    pub min: f64,
    pub max: f64,
    pub rate: f64,
    pub tolerance: f64,
}

/// Director's hierarchy (reference `director/configs.yaml`). The worker uses the `actor`,
/// `critic`, `actor_opt` and `critic_opt` sections; the manager's two critics (extrinsic and
/// exploration reward) use `critic` and `critic_opt`; every critic has its own return
/// normaliser (`return_norm`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DirectorConfig {
    /// Steps between two manager decisions (K), in imagination and when acting.
    pub goal_horizon: usize,
    /// The skill code: `skill_latents` one-hot categoricals of `skill_classes` classes.
    pub skill_latents: usize,
    pub skill_classes: usize,
    /// Imagined steps after each start state.
    pub imag_horizon: usize,
    /// Per-step discount of the worker and per-block discount of the manager.
    pub discount: f64,
    pub lambda: f64,
    /// Goal autoencoder: deterministic state -> skill logits, and skill -> state.
    pub goal_encoder: MlpConfig,
    pub goal_decoder: MlpConfig,
    /// KL (to the uniform prior, in nats) weight of the goal autoencoder.
    pub vae_kl: AutoAdaptConfig,
    pub vae_opt: OptimizerConfig,
    /// The manager's skill policy on `[deter, stoch]`.
    pub manager: MlpConfig,
    /// Uniform mixing of the manager's categoricals.
    pub manager_unimix: f64,
    /// Weight of the manager's entropy bonus, steered toward a normalised entropy (0: the
    /// policy is deterministic, 1: uniform) per skill latent.
    pub manager_entropy: AutoAdaptConfig,
    pub manager_opt: OptimizerConfig,
    /// Weights of the manager's reward streams: task reward and exploration reward (the goal
    /// autoencoder's reconstruction error of the state).
    pub extrinsic_weight: f64,
    pub exploration_weight: f64,
    /// Normalise the manager's summed advantage and the worker's advantage by an EMA of their
    /// mean and standard deviation (the reference's `advnorm: {impl: mean_std}`), after each
    /// stream's return normalisation. On by default, as in the reference (and measured: it is
    /// part of every configuration that solves the random-target point reach).
    pub normalise_advantage: bool,
    /// Decay of that EMA (the reference: 0.99).
    pub advantage_decay: f64,
    /// Steer the worker's entropy weight per action dimension toward `worker_entropy.target`
    /// of normalised entropy (0 at `actor.min_std`, 1 at `actor.max_std`), starting at
    /// `actor.entropy` (the reference's `actent: {impl: mult, target: 0.5}` with
    /// `actent_norm` and `actent_perdim`). Off: the fixed bonus `actor.entropy` on the raw
    /// entropy, as the flat actor has.
    pub adapt_worker_entropy: bool,
    pub worker_entropy: AutoAdaptConfig,
    /// Condition the goal autoencoder on a context state (the reference's
    /// `goal_encoder.inputs: [goal, context]`, `goal_decoder.inputs: [skill, context]`; off
    /// in its defaults): a skill then names the state `goal_horizon` steps on relative to
    /// the state where the manager picks it. Training needs batch sequences longer than
    /// `goal_horizon`.
    pub goal_context: bool,
}

impl Default for DirectorConfig {
    fn default() -> Self {
        DirectorConfig {
            goal_horizon: 8,
            skill_latents: 8,
            skill_classes: 8,
            imag_horizon: 16,
            discount: 0.99,
            lambda: 0.95,
            goal_encoder: MlpConfig {
                layers: 2,
                units: 512,
            },
            goal_decoder: MlpConfig {
                layers: 2,
                units: 512,
            },
            vae_kl: AutoAdaptConfig {
                target: 10.0,
                min: 1e-5,
                max: 1.0,
                rate: 0.1,
                tolerance: 0.1,
            },
            vae_opt: OptimizerConfig {
                lr: 1e-4,
                eps: 1e-6,
                clip: 100.0,
                beta1: 0.9,
                beta2: 0.999,
            },
            manager: MlpConfig {
                layers: 2,
                units: 512,
            },
            manager_unimix: 0.01,
            manager_entropy: AutoAdaptConfig {
                target: 0.5,
                min: 1e-5,
                max: 100.0,
                rate: 0.1,
                tolerance: 0.1,
            },
            manager_opt: OptimizerConfig {
                lr: 1e-4,
                eps: 1e-6,
                clip: 100.0,
                beta1: 0.9,
                beta2: 0.999,
            },
            extrinsic_weight: 1.0,
            exploration_weight: 0.1,
            normalise_advantage: true,
            advantage_decay: 0.99,
            adapt_worker_entropy: false,
            worker_entropy: AutoAdaptConfig {
                target: 0.5,
                min: 1e-5,
                max: 100.0,
                rate: 0.1,
                tolerance: 0.1,
            },
            goal_context: false,
        }
    }
}

fn one() -> u64 {
    1
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            agent: AgentKind::Dreamerv3,
            device: "cpu".to_string(),
            precision: Precision::Fp32,
            sync_timings: false,
            metrics_every: 1,
            noise_on_device: false,
            seed: 0,
            action_repeat: 0,
            task_conditioning: TaskConditioning::Reward,
            proprio_size: 0,
            action_size: 0,
            freeze: Vec::new(),
            encoder: EncoderConfig {
                cnn_depth: 32,
                mlp_layers: 2,
                mlp_units: 512,
                reward_repeats: 32,
            },
            rssm: RssmConfig {
                deter: 512,
                units: 512,
                stoch: 32,
                classes: 32,
                unimix: 0.01,
                action_clip: 1.0,
            },
            decoder: DecoderConfig {
                cnn_depth: 32,
                mlp_layers: 2,
                mlp_units: 512,
            },
            reward_head: TwoHotHeadConfig {
                layers: 2,
                units: 512,
                bins: 255,
            },
            cont_head: MlpConfig {
                layers: 2,
                units: 512,
            },
            loss_scales: LossScales {
                image: 1.0,
                proprio: 1.0,
                reward: 1.0,
                cont: 1.0,
                dynamics: 0.5,
                representation: 0.1,
            },
            kl: KlConfig { free_nats: 1.0 },
            model_opt: OptimizerConfig {
                lr: 1e-4,
                eps: 1e-8,
                clip: 1000.0,
                beta1: 0.9,
                beta2: 0.999,
            },
            actor: ActorConfig {
                layers: 2,
                units: 512,
                min_std: 0.1,
                max_std: 1.0,
                entropy: 3e-4,
            },
            critic: CriticConfig {
                layers: 2,
                units: 512,
                bins: 255,
                slow_fraction: 0.02,
                slow_period: 1,
                slow_regularizer: 1.0,
            },
            actor_opt: OptimizerConfig {
                lr: 3e-5,
                eps: 1e-5,
                clip: 100.0,
                beta1: 0.9,
                beta2: 0.999,
            },
            critic_opt: OptimizerConfig {
                lr: 3e-5,
                eps: 1e-5,
                clip: 100.0,
                beta1: 0.9,
                beta2: 0.999,
            },
            imagination: ImaginationConfig {
                horizon: 15,
                discount: 0.997,
                lambda: 0.95,
            },
            return_norm: ReturnNormConfig {
                decay: 0.99,
                low_percentile: 5.0,
                high_percentile: 95.0,
                min_range: 1.0,
            },
            director: DirectorConfig::default(),
        }
    }
}

/// The presets shipped with the crate, as TOML data (differences from the defaults).
const PRESETS: &[(&str, &str)] = &[
    ("tiny", include_str!("../presets/tiny.toml")),
    ("small", include_str!("../presets/small.toml")),
    ("medium", include_str!("../presets/medium.toml")),
    ("director", include_str!("../presets/director.toml")),
];

impl AgentConfig {
    /// Names of the presets `preset` accepts.
    pub fn preset_names() -> Vec<String> {
        PRESETS.iter().map(|(n, _)| n.to_string()).collect()
    }

    /// A preset with overrides `"dotted.name=value"` applied in order. Values are TOML
    /// (`rssm.deter=128`, `freeze=["wm"]`); one that does not parse as TOML is a string
    /// (`device=cuda:0`).
    pub fn preset<S: AsRef<str>>(name: &str, overrides: &[S]) -> Result<AgentConfig, ConfigError> {
        let text = PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| ConfigError::UnknownPreset {
                name: name.to_string(),
                known: Self::preset_names(),
            })?;
        let mut table = default_table();
        merge(&mut table, &parse_table(text)?, "")?;
        for text in overrides {
            apply_override(&mut table, text.as_ref())?;
        }
        from_table(table)
    }

    /// A config from TOML text, completed from the defaults.
    pub fn from_toml_str(text: &str) -> Result<AgentConfig, ConfigError> {
        let mut table = default_table();
        merge(&mut table, &parse_table(text)?, "")?;
        from_table(table)
    }

    /// The full config as TOML text (every field written).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("an AgentConfig always serialises")
    }

    /// Applies overrides `"dotted.name=value"` to this config.
    pub fn with_overrides<S: AsRef<str>>(
        &self,
        overrides: &[S],
    ) -> Result<AgentConfig, ConfigError> {
        let mut table = to_table(self);
        for text in overrides {
            apply_override(&mut table, text.as_ref())?;
        }
        from_table(table)
    }

    /// This config (a checkpoint's) with `overrides` for going on training from it (a
    /// FineTune): only fields that leave every network and every piece of checkpointed
    /// state as they are may change ([`FINE_TUNABLE`]: the device, optimisers, loss
    /// weights, horizons, entropy and return settings). Any other changed field is an error
    /// naming it, and so is a bad override.
    pub fn with_fine_tune_overrides<S: AsRef<str>>(
        &self,
        overrides: &[S],
    ) -> Result<AgentConfig, ConfigError> {
        let tuned = self.with_overrides(overrides)?;
        let (mut before, mut after) = (Vec::new(), Vec::new());
        leaves("", &toml::Value::Table(to_table(self)), &mut before);
        leaves("", &toml::Value::Table(to_table(&tuned)), &mut after);
        for ((name, old), (_, new)) in before.iter().zip(&after) {
            if old != new && !fine_tunable(name) {
                return Err(ConfigError::NotFineTunable {
                    field: name.clone(),
                    allowed: FINE_TUNABLE.to_vec(),
                });
            }
        }
        Ok(tuned)
    }

    /// Env steps per agent step of this config's agent: `action_repeat`, or the agent's
    /// default where it is 0.
    pub fn env_action_repeat(&self) -> u32 {
        if self.action_repeat == 0 {
            self.agent.default_action_repeat()
        } else {
            self.action_repeat
        }
    }

    /// The torch device this config names.
    pub fn tch_device(&self) -> Result<tch::Device, ConfigError> {
        let bad = |reason: &str| ConfigError::BadValue {
            field: "device",
            value: format!("'{}'", self.device),
            reason: reason.to_string(),
        };
        match self.device.as_str() {
            "cpu" => Ok(tch::Device::Cpu),
            "cuda" => Ok(tch::Device::Cuda(0)),
            other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(index)) => Ok(tch::Device::Cuda(index)),
                _ => Err(bad("expected \"cpu\", \"cuda\" or \"cuda:N\"")),
            },
        }
    }

    /// Trainable weights of the agent this config builds, counted from its layer shapes:
    /// dense and convolution weights (biases and norm scales are left out; they are under
    /// 1% at every preset). A float, so that absurd sizes count without overflow; the
    /// orchestrator refuses jobs above a cap with it, before anything is allocated.
    pub fn parameter_estimate(&self) -> f64 {
        let mlp = |inputs: usize, layers: usize, units: usize, outputs: usize| -> f64 {
            let (mut total, mut width) = (0.0, inputs as f64);
            for _ in 0..layers {
                total += width * units as f64;
                width = units as f64;
            }
            total + width * outputs as f64
        };
        let (d, u) = (self.rssm.deter as f64, self.rssm.units as f64);
        let sc = (self.rssm.stoch * self.rssm.classes) as f64;
        let (a, p) = (self.action_size as f64, self.proprio_size);
        let feat = d + sc;
        let stages = crate::nets::conv_stages(crate::batch::IMAGE_SIZE);
        let channels = crate::batch::IMAGE_CHANNELS as f64;
        let mut total = 0.0;
        // Encoder: 4x4 convolutions depth * 2^i.
        let (mut cin, depth) = (channels, self.encoder.cnn_depth as f64);
        for i in 0..stages {
            let out = depth * 2f64.powi(i as i32);
            total += 16.0 * cin * out;
            cin = out;
        }
        let mut embed = cin * 16.0;
        if p > 0 {
            let e = &self.encoder;
            total += mlp(p, e.mlp_layers - 1, e.mlp_units, e.mlp_units);
            embed += e.mlp_units as f64;
        }
        embed += self.encoder.reward_repeats as f64;
        // Decoder: feat -> 4x4 x base, then transposed convolutions halving to the image.
        let base = self.decoder.cnn_depth as f64 * 2f64.powi(stages as i32 - 1);
        total += feat * 16.0 * base;
        let mut cin = base;
        for i in 0..stages {
            let out = if i + 1 == stages { channels } else { cin / 2.0 };
            total += 16.0 * cin * out;
            cin = out;
        }
        if p > 0 {
            let dd = &self.decoder;
            total += mlp(feat as usize, dd.mlp_layers, dd.mlp_units, p);
        }
        // RSSM: GRU input and gates, prior (img_out, img_stats), posterior (obs_*).
        total += (sc + a) * u + (d + u) * 3.0 * d + d * u + 2.0 * u * sc + (d + embed) * u;
        let f = feat as usize;
        let (rh, ch) = (&self.reward_head, &self.cont_head);
        total += mlp(f, rh.layers, rh.units, rh.bins) + mlp(f, ch.layers, ch.units, 1);
        let (actor, critic) = (&self.actor, &self.critic);
        let actor_of = |inputs: usize| mlp(inputs, actor.layers, actor.units, 2 * self.action_size);
        let critic_of = |inputs: usize| mlp(inputs, critic.layers, critic.units, critic.bins);
        match self.agent {
            AgentKind::Dreamerv3 => total + actor_of(f) + critic_of(f),
            AgentKind::Director => {
                let dir = &self.director;
                let skill = dir.skill_latents * dir.skill_classes;
                let deter = self.rssm.deter;
                let context = if dir.goal_context { deter } else { 0 };
                let (ge, gd, m) = (&dir.goal_encoder, &dir.goal_decoder, &dir.manager);
                total
                    + mlp(deter + context, ge.layers, ge.units, skill)
                    + mlp(skill + context, gd.layers, gd.units, deter)
                    + mlp(f, m.layers, m.units, skill)
                    + 2.0 * critic_of(f)
                    + actor_of(f + deter)
                    + critic_of(f + deter)
            }
        }
    }

    /// Checks the values that the types alone do not (sizes set, ranges, device present on
    /// this machine).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_for(Some(tch::Cuda::device_count()))
    }

    /// [`validate`](Self::validate) for a machine with `cuda_devices` CUDA devices (`None`:
    /// the device's index is not checked, only its form), e.g. where the process that runs
    /// the agent is not this one.
    pub fn validate_for(&self, cuda_devices: Option<i64>) -> Result<(), ConfigError> {
        fn check(
            ok: bool,
            field: &'static str,
            value: String,
            reason: &str,
        ) -> Result<(), ConfigError> {
            if ok {
                Ok(())
            } else {
                Err(ConfigError::BadValue {
                    field,
                    value,
                    reason: reason.to_string(),
                })
            }
        }
        check(
            self.metrics_every >= 1,
            "metrics_every",
            self.metrics_every.to_string(),
            "must be at least 1 (read the metrics every this many updates)",
        )?;
        let device = self.tch_device()?;
        if let (tch::Device::Cuda(index), Some(count)) = (device, cuda_devices) {
            check(
                (index as i64) < count,
                "device",
                format!("'{}'", self.device),
                &format!("this machine has {count} CUDA device(s); use \"cpu\" or an index below {count}"),
            )?;
        }
        check(
            self.action_repeat <= MAX_ACTION_REPEAT,
            "action_repeat",
            self.action_repeat.to_string(),
            &format!(
                "must be between 1 and {MAX_ACTION_REPEAT} env steps per agent step, or 0 for \
                 the agent's default (dreamerv3 2, director 1)"
            ),
        )?;
        check(
            self.action_size > 0,
            "action_size",
            "0".into(),
            "must be set to the environment's action size (e.g. override \"action_size=6\")",
        )?;
        for (field, v) in [
            ("encoder.cnn_depth", self.encoder.cnn_depth),
            ("decoder.cnn_depth", self.decoder.cnn_depth),
            ("rssm.deter", self.rssm.deter),
            ("rssm.units", self.rssm.units),
            ("rssm.stoch", self.rssm.stoch),
            ("reward_head.units", self.reward_head.units),
            ("cont_head.units", self.cont_head.units),
            ("actor.units", self.actor.units),
            ("critic.units", self.critic.units),
            ("imagination.horizon", self.imagination.horizon),
            ("critic.slow_period", self.critic.slow_period as usize),
        ] {
            check(v > 0, field, v.to_string(), "must be > 0")?;
        }
        if self.proprio_size > 0 {
            check(
                self.encoder.mlp_units > 0,
                "encoder.mlp_units",
                "0".into(),
                "must be > 0 when proprio_size > 0",
            )?;
            check(
                self.decoder.mlp_units > 0,
                "decoder.mlp_units",
                "0".into(),
                "must be > 0 when proprio_size > 0",
            )?;
        }
        check(
            self.rssm.classes >= 2,
            "rssm.classes",
            self.rssm.classes.to_string(),
            "must be >= 2",
        )?;
        check(
            (0.0..1.0).contains(&self.rssm.unimix),
            "rssm.unimix",
            self.rssm.unimix.to_string(),
            "must be in [0, 1)",
        )?;
        check(
            self.reward_head.bins >= 2,
            "reward_head.bins",
            self.reward_head.bins.to_string(),
            "must be >= 2",
        )?;
        check(
            self.critic.bins >= 2,
            "critic.bins",
            self.critic.bins.to_string(),
            "must be >= 2",
        )?;
        let d = self.imagination.discount;
        check(
            d > 0.0 && d <= 1.0,
            "imagination.discount",
            d.to_string(),
            "must be in (0, 1]",
        )?;
        let l = self.imagination.lambda;
        check(
            (0.0..=1.0).contains(&l),
            "imagination.lambda",
            l.to_string(),
            "must be in [0, 1]",
        )?;
        let (lo, hi) = (
            self.return_norm.low_percentile,
            self.return_norm.high_percentile,
        );
        check(
            (0.0..=100.0).contains(&lo) && (0.0..=100.0).contains(&hi) && lo < hi,
            "return_norm.low_percentile",
            format!("{lo} (high {hi})"),
            "percentiles must satisfy 0 <= low < high <= 100",
        )?;
        check(
            self.return_norm.min_range > 0.0,
            "return_norm.min_range",
            self.return_norm.min_range.to_string(),
            "must be > 0",
        )?;
        check(
            0.0 < self.actor.min_std && self.actor.min_std <= self.actor.max_std,
            "actor.min_std",
            format!("{} (max_std {})", self.actor.min_std, self.actor.max_std),
            "must satisfy 0 < min_std <= max_std",
        )?;
        for (field, opt) in [
            ("model_opt.lr", &self.model_opt),
            ("actor_opt.lr", &self.actor_opt),
            ("critic_opt.lr", &self.critic_opt),
        ] {
            check(
                opt.lr > 0.0 && opt.eps > 0.0,
                field,
                format!("{} (eps {})", opt.lr, opt.eps),
                "lr and eps must be > 0",
            )?;
        }
        self.validate_director(&check)?;
        crate::freeze::FreezeMask::new(self.agent, &self.freeze)?;
        Ok(())
    }

    fn validate_director(&self, check: &Check) -> Result<(), ConfigError> {
        let d = &self.director;
        check(
            d.goal_horizon >= 1,
            "director.goal_horizon",
            d.goal_horizon.to_string(),
            "must be >= 1 (steps between manager decisions; 1 lets the manager pick a goal every step)",
        )?;
        for (field, v) in [
            ("director.skill_latents", d.skill_latents),
            ("director.imag_horizon", d.imag_horizon),
            ("director.goal_encoder.units", d.goal_encoder.units),
            ("director.goal_decoder.units", d.goal_decoder.units),
            ("director.manager.units", d.manager.units),
        ] {
            check(v > 0, field, v.to_string(), "must be > 0")?;
        }
        check(
            d.skill_classes >= 2,
            "director.skill_classes",
            d.skill_classes.to_string(),
            "must be >= 2",
        )?;
        check(
            d.discount > 0.0 && d.discount <= 1.0,
            "director.discount",
            d.discount.to_string(),
            "must be in (0, 1]",
        )?;
        check(
            (0.0..=1.0).contains(&d.lambda),
            "director.lambda",
            d.lambda.to_string(),
            "must be in [0, 1]",
        )?;
        check(
            (0.0..1.0).contains(&d.advantage_decay),
            "director.advantage_decay",
            d.advantage_decay.to_string(),
            "must be in [0, 1)",
        )?;
        check(
            (0.0..1.0).contains(&d.manager_unimix),
            "director.manager_unimix",
            d.manager_unimix.to_string(),
            "must be in [0, 1)",
        )?;
        for (field, a) in [
            ("director.vae_kl", &d.vae_kl),
            ("director.manager_entropy", &d.manager_entropy),
            ("director.worker_entropy", &d.worker_entropy),
        ] {
            check(
                0.0 < a.min && a.min <= a.max && a.rate >= 0.0 && a.tolerance >= 0.0,
                field,
                format!(
                    "min {} max {} rate {} tolerance {}",
                    a.min, a.max, a.rate, a.tolerance
                ),
                "must satisfy 0 < min <= max, rate >= 0 and tolerance >= 0",
            )?;
        }
        for (field, opt) in [
            ("director.vae_opt.lr", &d.vae_opt),
            ("director.manager_opt.lr", &d.manager_opt),
        ] {
            check(
                opt.lr > 0.0 && opt.eps > 0.0,
                field,
                format!("{} (eps {})", opt.lr, opt.eps),
                "lr and eps must be > 0",
            )?;
        }
        Ok(())
    }
}

/// `check(ok, field, value, reason)`: a `BadValue` error unless `ok`.
type Check = dyn Fn(bool, &'static str, String, &str) -> Result<(), ConfigError>;

fn parse_table(text: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::Toml {
        message: e.to_string(),
    })
}

/// The largest `action_repeat` a config may ask for.
pub const MAX_ACTION_REPEAT: u32 = 100;

/// The config fields (a name ending in `.`: every field under it) that a run going on from
/// a checkpoint may change: none of them shapes a network or decides which state (norm
/// statistics, adaptive weights) the checkpoint holds.
pub const FINE_TUNABLE: &[&str] = &[
    "device",
    "precision",
    "sync_timings",
    "metrics_every",
    "noise_on_device",
    "model_opt.",
    "actor_opt.",
    "critic_opt.",
    "loss_scales.",
    "kl.",
    "imagination.",
    "return_norm.",
    "rssm.unimix",
    "rssm.action_clip",
    "actor.entropy",
    "actor.min_std",
    "actor.max_std",
    "critic.slow_fraction",
    "critic.slow_period",
    "critic.slow_regularizer",
    "director.goal_horizon",
    "director.imag_horizon",
    "director.discount",
    "director.lambda",
    "director.vae_kl.",
    "director.vae_opt.",
    "director.manager_unimix",
    "director.manager_entropy.",
    "director.manager_opt.",
    "director.extrinsic_weight",
    "director.exploration_weight",
    "director.advantage_decay",
    "director.worker_entropy.",
];

fn fine_tunable(name: &str) -> bool {
    FINE_TUNABLE
        .iter()
        .any(|allowed| match allowed.strip_suffix('.') {
            Some(table) => name.starts_with(allowed) || name == table,
            None => name == *allowed,
        })
}

/// Every leaf of `value` as (dotted name, value), in the table's (sorted) order.
fn leaves(prefix: &str, value: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match value {
        toml::Value::Table(table) => {
            for (key, value) in table {
                leaves(&join(prefix, key), value, out);
            }
        }
        leaf => out.push((prefix.to_string(), leaf.clone())),
    }
}

fn to_table(config: &AgentConfig) -> toml::Table {
    toml::Table::try_from(config).expect("an AgentConfig always serialises to a table")
}

fn default_table() -> toml::Table {
    to_table(&AgentConfig::default())
}

fn from_table(table: toml::Table) -> Result<AgentConfig, ConfigError> {
    // Through text, so that a type error names the line and the key.
    let text = toml::to_string(&table).expect("a TOML table always serialises");
    toml::from_str(&text).map_err(|e| ConfigError::Toml {
        message: e.to_string(),
    })
}

fn known_keys(table: &toml::Table) -> Vec<String> {
    table.keys().cloned().collect()
}

fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// Merges `over` into `base`; every key of `over` must already exist in `base`.
fn merge(base: &mut toml::Table, over: &toml::Table, prefix: &str) -> Result<(), ConfigError> {
    for (key, value) in over {
        let field = join(prefix, key);
        let known = known_keys(base);
        let slot = base.get_mut(key).ok_or_else(|| ConfigError::UnknownField {
            field: field.clone(),
            known,
        })?;
        match (slot, value) {
            (toml::Value::Table(inner), toml::Value::Table(v)) => merge(inner, v, &field)?,
            (toml::Value::Table(inner), _) => {
                return Err(ConfigError::NotALeaf {
                    field,
                    known: known_keys(inner),
                })
            }
            (slot, _) => *slot = value.clone(),
        }
    }
    Ok(())
}

fn apply_override(table: &mut toml::Table, text: &str) -> Result<(), ConfigError> {
    let (name, raw) = text
        .split_once('=')
        .map(|(n, v)| (n.trim(), v.trim()))
        .filter(|(n, _)| !n.is_empty())
        .ok_or_else(|| ConfigError::BadOverride {
            text: text.to_string(),
        })?;
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let mut path: Vec<&str> = name.split('.').collect();
    let leaf = path.pop().expect("split yields at least one part");
    let mut nested = toml::Table::new();
    nested.insert(leaf.to_string(), value);
    for part in path.iter().rev() {
        let mut outer = toml::Table::new();
        outer.insert(part.to_string(), toml::Value::Table(nested));
        nested = outer;
    }
    merge(table, &nested, "")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fine_tune_may_change_optimisers_and_horizons_but_no_network_shape() {
        let checkpoint = AgentConfig::preset(
            "tiny",
            &[
                "agent=\"director\"",
                "action_size=2",
                "director.normalise_advantage=true",
            ],
        )
        .unwrap();
        let tuned = checkpoint
            .with_fine_tune_overrides(&[
                "model_opt.lr=3e-4",
                "director.manager_opt.lr=1e-3",
                "director.goal_horizon=4",
                "device=\"cuda:0\"",
                "loss_scales.reward=10.0",
            ])
            .unwrap();
        assert_eq!(tuned.model_opt.lr, 3e-4);
        assert_eq!(tuned.director.manager_opt.lr, 1e-3);
        assert_eq!(tuned.director.goal_horizon, 4);
        assert_eq!(tuned.device, "cuda:0");
        assert_eq!(tuned.loss_scales.reward, 10.0);
        assert_eq!(
            (tuned.rssm.clone(), tuned.encoder.clone()),
            (checkpoint.rssm.clone(), checkpoint.encoder.clone())
        );
        // Setting a field to the value it has changes nothing, so it is allowed.
        assert_eq!(
            checkpoint
                .with_fine_tune_overrides(&["rssm.deter=64"])
                .unwrap(),
            checkpoint
        );
        for (text, field) in [
            ("rssm.deter=128", "rssm.deter"),
            ("encoder.cnn_depth=16", "encoder.cnn_depth"),
            ("director.goal_context=true", "director.goal_context"),
            (
                "director.normalise_advantage=false",
                "director.normalise_advantage",
            ),
            ("agent=\"dreamerv3\"", "agent"),
            ("action_size=3", "action_size"),
        ] {
            let message = checkpoint
                .with_fine_tune_overrides(&[text])
                .unwrap_err()
                .to_string();
            assert!(
                message.starts_with(&format!("config field '{field}' cannot change")),
                "{text}: {message}"
            );
            assert!(message.contains("model_opt."), "{message}");
        }
        let message = checkpoint
            .with_fine_tune_overrides(&["rssm.detr=3"])
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("unknown config field 'rssm.detr'"),
            "{message}"
        );
    }

    #[test]
    fn the_director_preset_follows_the_references_defaults() {
        let c = AgentConfig::preset("director", &["agent=\"director\"", "action_size=8"]).unwrap();
        c.validate_for(None).unwrap();
        assert_eq!(
            (c.rssm.deter, c.rssm.units, c.rssm.stoch, c.rssm.classes),
            (1024, 1024, 32, 32)
        );
        assert_eq!((c.encoder.cnn_depth, c.decoder.cnn_depth), (64, 64));
        for mlp in [
            (c.reward_head.layers, c.reward_head.units),
            (c.cont_head.layers, c.cont_head.units),
            (c.actor.layers, c.actor.units),
            (c.critic.layers, c.critic.units),
            (
                c.director.goal_encoder.layers,
                c.director.goal_encoder.units,
            ),
            (
                c.director.goal_decoder.layers,
                c.director.goal_decoder.units,
            ),
            (c.director.manager.layers, c.director.manager.units),
        ] {
            assert_eq!(mlp, (4, 512));
        }
        for opt in [
            &c.model_opt,
            &c.actor_opt,
            &c.critic_opt,
            &c.director.vae_opt,
            &c.director.manager_opt,
        ] {
            assert_eq!((opt.lr, opt.eps, opt.clip), (1e-4, 1e-6, 100.0));
        }
        assert_eq!(
            (
                c.director.goal_horizon,
                c.director.imag_horizon,
                c.director.discount
            ),
            (8, 16, 0.99)
        );
        assert_eq!((c.director.skill_latents, c.director.skill_classes), (8, 8));
        assert!(c.director.normalise_advantage && c.director.adapt_worker_entropy);
        assert_eq!((c.critic.slow_fraction, c.critic.slow_period), (1.0, 100));
        assert_eq!((c.actor.min_std, c.actor.entropy), (0.03, 3e-3));
        assert_eq!(c.loss_scales.reward, 10.0);
        let small = AgentConfig::preset("small", &["agent=\"director\"", "action_size=8"]).unwrap();
        let ratio = c.parameter_estimate() / small.parameter_estimate();
        println!(
            "director preset: {:.1}M weights, {ratio:.2}x small",
            c.parameter_estimate() / 1e6
        );
        assert!((2.0..8.0).contains(&ratio), "{ratio}");
    }

    #[test]
    fn tiny_preset_has_the_documented_sizes() {
        let c = AgentConfig::preset::<&str>("tiny", &[]).unwrap();
        assert_eq!(c.encoder.cnn_depth, 8);
        assert_eq!(c.decoder.cnn_depth, 8);
        assert_eq!(
            (c.rssm.deter, c.rssm.units, c.rssm.stoch, c.rssm.classes),
            (64, 64, 8, 8)
        );
        assert_eq!(c.actor.units, 64);
        assert_eq!(c.critic.units, 64);
        // Untouched fields keep their one default.
        assert_eq!(c.actor_opt.lr, 3e-5);
        assert_eq!(c.model_opt.eps, 1e-8);
    }

    #[test]
    fn small_and_medium_follow_the_reference_sizes() {
        let s = AgentConfig::preset::<&str>("small", &[]).unwrap();
        assert_eq!(
            (
                s.encoder.cnn_depth,
                s.rssm.deter,
                s.rssm.units,
                s.actor.layers
            ),
            (32, 512, 512, 2)
        );
        assert_eq!((s.rssm.stoch, s.rssm.classes), (32, 32));
        let m = AgentConfig::preset::<&str>("medium", &[]).unwrap();
        assert_eq!(
            (
                m.encoder.cnn_depth,
                m.rssm.deter,
                m.rssm.units,
                m.critic.layers
            ),
            (48, 1024, 640, 3)
        );
    }

    #[test]
    fn overrides_set_nested_fields_lists_and_strings() {
        let c = AgentConfig::preset(
            "tiny",
            &[
                "rssm.deter=128",
                "freeze=[\"wm\"]",
                "device=cuda:1",
                "actor_opt.lr=1e-3",
            ],
        )
        .unwrap();
        assert_eq!(c.rssm.deter, 128);
        assert_eq!(c.freeze, vec!["wm".to_string()]);
        assert_eq!(c.device, "cuda:1");
        assert_eq!(c.actor_opt.lr, 1e-3);
        assert_eq!(c.critic_opt.lr, 3e-5);
    }

    #[test]
    fn unknown_override_field_is_an_error_naming_it() {
        let err = AgentConfig::preset("tiny", &["rssm.detr=128"]).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(err, ConfigError::UnknownField { ref field, .. } if field == "rssm.detr"),
            "{msg}"
        );
        assert!(msg.contains("deter"), "lists known fields: {msg}");
    }

    #[test]
    fn unknown_field_in_toml_text_is_an_error_naming_it() {
        let err = AgentConfig::from_toml_str("[critic]\nslow_frac = 0.1\n").unwrap_err();
        assert!(
            matches!(err, ConfigError::UnknownField { ref field, .. } if field == "critic.slow_frac"),
            "{err}"
        );
    }

    #[test]
    fn unknown_preset_lists_the_known_ones() {
        let err = AgentConfig::preset::<&str>("huge", &[]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "unknown preset 'huge'; known presets: tiny, small, medium, director"
        );
    }

    #[test]
    fn wrongly_typed_override_names_the_key() {
        let err = AgentConfig::preset("tiny", &["rssm.deter=abc"]).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, ConfigError::Toml { .. }), "{msg}");
        assert!(msg.contains("deter"), "{msg}");
    }

    #[test]
    fn partial_table_keeps_that_tables_own_defaults() {
        let c = AgentConfig::from_toml_str("[actor_opt]\nlr = 1e-4\n").unwrap();
        assert_eq!(c.actor_opt.lr, 1e-4);
        assert_eq!(c.actor_opt.eps, 1e-5);
        assert_eq!(c.actor_opt.clip, 100.0);
    }

    #[test]
    fn with_overrides_changes_only_the_named_fields() {
        let base = AgentConfig::preset("tiny", &["action_size=3"]).unwrap();
        let tuned = base
            .with_overrides(&["actor_opt.lr=1e-4", "freeze=[\"wm\"]"])
            .unwrap();
        assert_eq!(tuned.actor_opt.lr, 1e-4);
        assert_eq!(tuned.freeze, vec!["wm".to_string()]);
        assert_eq!(
            AgentConfig {
                actor_opt: base.actor_opt.clone(),
                freeze: vec![],
                ..tuned
            },
            base
        );
        assert!(base.with_overrides(&["actor_opt"]).is_err());
        assert!(matches!(
            base.with_overrides(&["actor_opt=1"]),
            Err(ConfigError::NotALeaf { .. })
        ));
    }

    #[test]
    fn config_round_trips_through_toml() {
        let c = AgentConfig::preset("tiny", &["action_size=3", "proprio_size=5"]).unwrap();
        assert_eq!(AgentConfig::from_toml_str(&c.to_toml_string()).unwrap(), c);
    }

    #[test]
    fn director_defaults_follow_the_reference_and_tiny_sizes_are_small() {
        let d = AgentConfig::default().director;
        assert_eq!(
            (
                d.goal_horizon,
                d.skill_latents,
                d.skill_classes,
                d.imag_horizon
            ),
            (8, 8, 8, 16)
        );
        assert_eq!((d.discount, d.lambda), (0.99, 0.95));
        assert_eq!(
            (d.vae_kl.target, d.vae_kl.min, d.vae_kl.max),
            (10.0, 1e-5, 1.0)
        );
        assert_eq!(d.manager_entropy.target, 0.5);
        assert_eq!((d.extrinsic_weight, d.exploration_weight), (1.0, 0.1));
        let tiny = AgentConfig::preset::<&str>("tiny", &[]).unwrap().director;
        assert_eq!(
            (
                tiny.goal_encoder.units,
                tiny.goal_decoder.units,
                tiny.manager.units
            ),
            (64, 64, 64)
        );
        // A config text without a [director] table (written before it existed) parses.
        let mut table = to_table(&AgentConfig::default());
        table.remove("director");
        let text = toml::to_string(&table).unwrap();
        let parsed: AgentConfig = toml::from_str(&text).unwrap();
        assert_eq!(parsed.director, DirectorConfig::default());
    }

    #[test]
    fn precision_is_fp32_unless_set_and_only_fp32_or_bf16() {
        let c = AgentConfig::preset("tiny", &["action_size=2"]).unwrap();
        assert_eq!(c.precision, Precision::Fp32);
        let c = AgentConfig::preset("tiny", &["action_size=2", "precision=\"bf16\""]).unwrap();
        assert_eq!(c.precision, Precision::Bf16);
        let err = AgentConfig::preset("tiny", &["action_size=2", "precision=\"fp16\""])
            .unwrap_err()
            .to_string();
        assert!(err.contains("fp16") && err.contains("bf16"), "{err}");
        // A config written before the field existed (an old checkpoint's) reads as fp32.
        let mut table = to_table(&c);
        table.remove("precision");
        let old: AgentConfig = toml::Value::Table(table).try_into().unwrap();
        assert_eq!(old.precision, Precision::Fp32);
    }

    #[test]
    fn action_repeat_is_the_agents_default_unless_set_and_not_fine_tunable() {
        let flat = AgentConfig::preset("tiny", &["action_size=2"]).unwrap();
        let director =
            AgentConfig::preset("tiny", &["action_size=2", "agent=\"director\""]).unwrap();
        assert_eq!((flat.action_repeat, flat.env_action_repeat()), (0, 2));
        assert_eq!(
            (director.action_repeat, director.env_action_repeat()),
            (0, 1)
        );
        let director2 = director.with_overrides(&["action_repeat=2"]).unwrap();
        assert_eq!(director2.env_action_repeat(), 2);
        director2.validate().unwrap();
        let msg = director
            .with_overrides(&["action_repeat=101"])
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("action_repeat") && msg.contains("100"),
            "{msg}"
        );
        // A checkpoint written before the field existed acts at its agent's default.
        let mut table = to_table(&director2);
        table.remove("action_repeat");
        let old: AgentConfig = toml::Value::Table(table).try_into().unwrap();
        assert_eq!(old.env_action_repeat(), 1);
        // A fine-tuning acts at the repeat its checkpoint was trained with.
        assert!(matches!(
            director2.with_fine_tune_overrides(&["action_repeat=1"]),
            Err(ConfigError::NotFineTunable { .. })
        ));
    }

    #[test]
    fn a_device_index_is_checked_against_the_devices_given() {
        let c = AgentConfig::preset("tiny", &["action_size=2", "device=cuda:7"]).unwrap();
        let msg = c.validate_for(Some(1)).unwrap_err().to_string();
        assert!(
            msg.contains("device") && msg.contains("1 CUDA device"),
            "{msg}"
        );
        c.validate_for(Some(8)).unwrap();
        c.validate_for(None).unwrap();
        let c = AgentConfig::preset("tiny", &["action_size=2", "device=cuda:x"]).unwrap();
        assert!(
            c.validate_for(None).is_err(),
            "the form is checked without a count"
        );
    }

    #[test]
    fn validate_requires_an_action_size_and_a_known_freeze_component() {
        let c = AgentConfig::preset::<&str>("tiny", &[]).unwrap();
        assert!(matches!(
            c.validate(),
            Err(ConfigError::BadValue {
                field: "action_size",
                ..
            })
        ));
        let c = AgentConfig::preset("tiny", &["action_size=2", "freeze=[\"worker\"]"]).unwrap();
        let msg = c.validate().unwrap_err().to_string();
        assert_eq!(
            msg,
            "unknown component 'worker' in freeze mask; a dreamerv3 agent has: wm, actor, critic"
        );
        let c = AgentConfig::preset("tiny", &["action_size=2", "device=gpu"]).unwrap();
        assert!(matches!(
            c.validate(),
            Err(ConfigError::BadValue {
                field: "device",
                ..
            })
        ));
    }
}
