//! What can be known of an agent without building it or reading its tensors: the parameter
//! count a config implies (`AgentConfig::parameter_estimate`, which the orchestrator caps
//! model sizes with) and a checkpoint's config and step from its header alone
//! (`read_checkpoint_header`).

mod common;

use common::api::TempDir;
use hrl_agent::{build, read_checkpoint_header, AgentConfig, CheckpointHeader};

/// Trainable parameters of a saved agent: every tensor has one Adam first moment,
/// `opt/<component path>/m/<name>`, of its own shape.
fn trainable_parameters(path: &std::path::Path) -> f64 {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    file.tensors()
        .iter()
        .filter(|(name, _)| name.starts_with("opt/") && name.contains("/m/"))
        .map(|(_, t)| t.shape().iter().product::<usize>() as f64)
        .sum()
}

#[test]
fn the_parameter_estimate_is_within_two_percent_of_the_built_agents_and_the_header_reads_back() {
    let dir = TempDir::new("estimate");
    for preset in ["tiny", "small"] {
        for agent in ["dreamerv3", "director"] {
            for proprio in [0, 4] {
                let config = AgentConfig::preset(
                    preset,
                    &[
                        format!("agent=\"{agent}\""),
                        "action_size=2".into(),
                        format!("proprio_size={proprio}"),
                    ],
                )
                .unwrap();
                let built = build(config.clone()).unwrap();
                let path = dir.path(&format!("{preset}-{agent}-{proprio}.ckpt"));
                built.save(&path).unwrap();
                let actual = trainable_parameters(&path);
                let estimate = config.parameter_estimate();
                let ratio = estimate / actual;
                assert!(
                    (0.98..=1.0).contains(&ratio),
                    "{preset} {agent} proprio {proprio}: estimate {estimate}, built {actual} ({ratio:.4})"
                );
                assert_eq!(
                    read_checkpoint_header(&path).unwrap(),
                    CheckpointHeader {
                        config: config.clone(),
                        step: 0
                    }
                );
            }
        }
    }
    // Absurd sizes count without overflow, far above any cap.
    let huge = AgentConfig::preset("tiny", &["action_size=2", "rssm.deter=200000"]).unwrap();
    assert!(
        huge.parameter_estimate() > 1e11,
        "{}",
        huge.parameter_estimate()
    );
}
