//! Writes valid encodings into the fuzz corpora (`seed_corpus <chunk dir> <batch dir>`), so
//! the fuzzers start from inputs that pass every check and mutate from there; each is
//! written twice, behind mode byte 0 (as it is) and 1 (envelope rewritten by the target).
use std::collections::BTreeMap;
use std::path::Path;

use hrl_agent::Batch;
use hrl_replay::{encode_batch, Chunk, Task, IMAGE_BYTES};

fn chunk(steps: usize, proprio_size: usize, action_size: usize, params: usize) -> Chunk {
    Chunk {
        actor_id: 7,
        env_index: 1,
        sequence: 3,
        first_env_step: 24,
        task: Task {
            name: "point_reach".into(),
            params: (0..params)
                .map(|i| (format!("p{i}"), i as f64 * 0.5))
                .collect::<BTreeMap<_, _>>(),
        },
        proprio_size,
        action_size,
        image: (0..steps * IMAGE_BYTES).map(|i| i as u8).collect(),
        proprio: (0..steps * proprio_size).map(|i| i as f32).collect(),
        action: (0..steps * action_size)
            .map(|i| if i % 2 == 0 { 0.5 } else { -1.0 })
            .collect(),
        reward: (0..steps).map(|i| i as f32 - 1.0).collect(),
        is_first: (0..steps).map(|i| u8::from(i == 0)).collect(),
        is_last: (0..steps).map(|i| u8::from(i + 1 == steps)).collect(),
        is_terminal: vec![0; steps],
        episode_id: vec![11; steps],
        policy_version: vec![2; steps],
    }
}

fn write(dir: &Path, name: &str, bytes: &[u8]) {
    for mode in [0u8, 1] {
        let mut input = vec![mode];
        input.extend_from_slice(bytes);
        std::fs::write(dir.join(format!("seed-{name}-{mode}")), input).unwrap();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (chunks, batches) = (Path::new(&args[1]), Path::new(&args[2]));
    std::fs::create_dir_all(chunks).unwrap();
    std::fs::create_dir_all(batches).unwrap();
    for (name, c) in [
        ("1step", chunk(1, 0, 1, 0)),
        ("2steps", chunk(2, 3, 2, 1)),
        ("4steps", chunk(4, 5, 2, 3)),
    ] {
        write(chunks, name, &c.encode());
    }
    for (name, (b, t, p, a)) in [("1x1", (1, 1, 0, 1)), ("2x3", (2, 3, 4, 2))] {
        let mut batch = Batch::zeros(b, t, p, a);
        batch
            .reward
            .iter_mut()
            .enumerate()
            .for_each(|(i, r)| *r = i as f32);
        write(batches, name, &encode_batch(&batch));
    }
}
