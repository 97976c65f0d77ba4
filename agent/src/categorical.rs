//! The categorical latents of the RSSM: `[.., stoch, classes]` logits, uniform mixing,
//! straight-through samples and the KL divergence summed over all latents.

use tch::{Kind, Tensor};

/// Log-probabilities of `(1 - unimix) * softmax(logits) + unimix / classes`, so that every
/// class keeps at least `unimix / classes` probability (no KL spikes from near-zero classes).
pub fn unimix_log_probs(logits: &Tensor, unimix: f64) -> Tensor {
    if unimix == 0.0 {
        return logits.log_softmax(-1, Kind::Float);
    }
    let classes = *logits.size().last().expect("logits have a class axis") as f64;
    (logits.softmax(-1, Kind::Float) * (1.0 - unimix) + unimix / classes).log()
}

/// One-hot samples (inverse CDF of `uniform` `[.., stoch]`, values in (0, 1)) with
/// straight-through gradients: the forward value is the one-hot sample, the gradient is that
/// of the probabilities.
pub fn sample_straight_through(log_probs: &Tensor, uniform: &Tensor) -> Tensor {
    let probs = log_probs.exp();
    let onehot = tch::no_grad(|| {
        let classes = *probs.size().last().expect("class axis");
        let index = probs
            .cumsum(-1, Kind::Float)
            .lt_tensor(&uniform.unsqueeze(-1))
            .sum_dim_intlist(-1, true, Kind::Int64)
            .clamp_max(classes - 1);
        probs.zeros_like().scatter_value(-1, &index, 1.0)
    });
    &onehot + &probs - probs.detach()
}

/// The most likely class of each latent, one-hot, without gradient.
pub fn mode(log_probs: &Tensor) -> Tensor {
    let index = log_probs.argmax(-1, true);
    log_probs
        .zeros_like()
        .scatter_value(-1, &index, 1.0)
        .detach()
}

/// `KL(p || q)` summed over latents and classes: `[.., stoch, classes] -> [..]`.
pub fn kl(log_p: &Tensor, log_q: &Tensor) -> Tensor {
    (log_p.exp() * (log_p - log_q)).sum_dim_intlist([-2, -1].as_slice(), false, Kind::Float)
}

/// How many classes of each latent are the most likely one for at least one state of the
/// batch, averaged over the latents: `[.., stoch, classes] -> []`. A latent stuck on one class
/// carries nothing; `classes` means every class is in use.
pub fn classes_used(log_p: &Tensor) -> Tensor {
    let shape = log_p.size();
    let flat = log_p
        .detach()
        .view([-1, shape[shape.len() - 2], shape[shape.len() - 1]]);
    mode(&flat)
        .amax(0, false)
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float)
}

/// Entropy summed over latents: `[.., stoch, classes] -> [..]`.
pub fn entropy(log_p: &Tensor) -> Tensor {
    -(log_p.exp() * log_p).sum_dim_intlist([-2, -1].as_slice(), false, Kind::Float)
}

/// The KL balancing terms with free nats applied to each after summing over the latents:
/// `dyn = max(free, KL(sg(post) || prior))` trains the prior toward the posterior,
/// `rep = max(free, KL(post || sg(prior)))` the posterior toward the prior.
pub fn kl_balance(
    post_log_probs: &Tensor,
    prior_log_probs: &Tensor,
    free_nats: f64,
) -> (Tensor, Tensor) {
    let dyn_loss = kl(&post_log_probs.detach(), prior_log_probs).clamp_min(free_nats);
    let rep_loss = kl(post_log_probs, &prior_log_probs.detach()).clamp_min(free_nats);
    (dyn_loss, rep_loss)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unimix_keeps_every_class_probability_above_one_percent_over_classes() {
        let logits =
            Tensor::from_slice(&[50.0f32, -50.0, 0.0, -80.0, 10.0, 3.0, -3.0, 0.0]).view([1, 2, 4]);
        let probs = unimix_log_probs(&logits, 0.01).exp();
        let min = probs.min().double_value(&[]);
        assert!(min >= 0.01 / 4.0 - 1e-9, "min prob {min}");
        let sums = probs.sum_dim_intlist(-1, false, Kind::Float);
        assert!((sums - 1.0).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn straight_through_gives_non_zero_gradients_to_logits() {
        let logits = Tensor::from_slice(&[0.3f32, -0.2, 1.0, 0.1, 0.0, 0.5])
            .view([2, 3])
            .set_requires_grad(true);
        let uniform = Tensor::from_slice(&[0.4f32, 0.9]);
        let sample = sample_straight_through(&unimix_log_probs(&logits, 0.01), &uniform);
        // The forward value is exactly one-hot.
        let values = Vec::<f32>::try_from(sample.detach().flatten(0, -1)).unwrap();
        assert!(
            values.iter().all(|v| *v == 0.0 || (*v - 1.0).abs() < 1e-6),
            "{values:?}"
        );
        assert_eq!(values.iter().filter(|v| **v > 0.5).count(), 2);
        // A loss on the sample reaches the logits.
        let weights = Tensor::from_slice(&[1.0f32, 2.0, 3.0, -1.0, 0.5, 4.0]).view([2, 3]);
        let loss = (sample * weights).sum(Kind::Float);
        let grad = Tensor::run_backward(&[loss], &[&logits], false, false).remove(0);
        let norm = grad.abs().sum(Kind::Float).double_value(&[]);
        assert!(norm > 1e-3, "gradient norm {norm}");
    }

    #[test]
    fn inverse_cdf_sampling_follows_the_probabilities() {
        let log_probs = Tensor::from_slice(&[0.2f32, 0.5, 0.3]).log().view([1, 3]);
        let pick = |u: f32| {
            let s = sample_straight_through(&log_probs, &Tensor::from_slice(&[u]));
            s.argmax(-1, false).int64_value(&[0])
        };
        assert_eq!((pick(0.1), pick(0.6), pick(0.75)), (0, 1, 2));
    }

    #[test]
    fn free_nats_clip_the_kl() {
        // Two latents of two classes; KL per latent summed, then clipped at 1 nat.
        let p = Tensor::from_slice(&[0.5f32, 0.5, 0.5, 0.5])
            .log()
            .view([1, 2, 2]);
        let q_near = Tensor::from_slice(&[0.6f32, 0.4, 0.5, 0.5])
            .log()
            .view([1, 2, 2]);
        let q_far = Tensor::from_slice(&[0.99f32, 0.01, 0.01, 0.99])
            .log()
            .view([1, 2, 2]);
        let near = kl(&p, &q_near).double_value(&[0]);
        assert!(near > 0.0 && near < 1.0, "{near}");
        let (dyn_near, rep_near) = kl_balance(&p, &q_near, 1.0);
        assert_eq!(dyn_near.double_value(&[0]), 1.0);
        assert_eq!(rep_near.double_value(&[0]), 1.0);
        let far = kl(&p, &q_far).double_value(&[0]);
        // 2 * (0.5 ln(0.5/0.99) + 0.5 ln(0.5/0.01)) = ln(0.25 / 0.0099)
        assert!((far - (0.25f64 / 0.0099).ln()).abs() < 1e-4, "{far}");
        let (dyn_far, _) = kl_balance(&p, &q_far, 1.0);
        assert!((dyn_far.double_value(&[0]) - far).abs() < 1e-6);
    }

    #[test]
    fn classes_used_counts_the_distinct_most_likely_classes_per_latent() {
        // Three states, two latents of four classes: latent 0 picks classes 0, 2, 2 (two in
        // use), latent 1 picks class 3 every time (one): mean 1.5.
        let probs = |first: usize, second: usize| {
            let mut p = [0.1f32; 8];
            p[first] = 0.7;
            p[4 + second] = 0.7;
            p
        };
        let values: Vec<f32> = [probs(0, 3), probs(2, 3), probs(2, 3)].concat();
        let log_p = Tensor::from_slice(&values).log().view([3, 2, 4]);
        assert_eq!(classes_used(&log_p).double_value(&[]), 1.5);
        // Leading axes are flattened: [1, 3, 2, 4] gives the same.
        assert_eq!(classes_used(&log_p.unsqueeze(0)).double_value(&[]), 1.5);
    }

    #[test]
    fn clipped_kl_passes_no_gradient() {
        let prior = Tensor::from_slice(&[0.6f32, 0.4])
            .log()
            .view([1, 1, 2])
            .set_requires_grad(true);
        let post = Tensor::from_slice(&[0.5f32, 0.5]).log().view([1, 1, 2]);
        let (dyn_loss, _) = kl_balance(&post, &prior, 1.0);
        let grad =
            Tensor::run_backward(&[dyn_loss.sum(Kind::Float)], &[&prior], false, false).remove(0);
        assert_eq!(grad.abs().sum(Kind::Float).double_value(&[]), 0.0);
    }
}
