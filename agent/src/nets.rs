//! Layers of the world model and the policies, after the reference's `nets.py`: a `Dense`
//! layer (linear, then LayerNorm and SiLU when asked; no bias before a norm), an `Mlp` of
//! them, and the CNN encoder/decoder of 4x4 stride-2 (transposed) convolutions with
//! LayerNorm over channels.
//!
//! Images flow in channels-last layout: an NHWC tensor permuted to NCHW is a channels-last
//! view, so the encoder never copies to change layout, the channel LayerNorm works on a
//! contiguous NHWC view, and the decoder hands back NHWC for the loss.

use tch::Tensor;

use crate::params::{Init, WeightInit};

/// LayerNorm epsilon of the reference (`jax.nn.standardize(..., epsilon=1e-3)`).
pub const NORM_EPS: f64 = 1e-3;

/// LayerNorm over the last axis with learned scale and offset.
pub struct LayerNorm {
    scale: Tensor,
    offset: Tensor,
}

impl LayerNorm {
    pub fn new(init: &mut Init, size: i64) -> LayerNorm {
        let mut init = init.sub("norm");
        LayerNorm {
            scale: init.ones("scale", &[size]),
            offset: init.zeros("offset", &[size]),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let size = self.scale.size()[0];
        x.layer_norm(
            [size],
            Some(&self.scale),
            Some(&self.offset),
            NORM_EPS,
            true,
        )
    }

    /// Over the channels of a channels-last NCHW tensor.
    pub fn forward_channels(&self, x: &Tensor) -> Tensor {
        self.forward(&x.permute([0, 2, 3, 1])).permute([0, 3, 1, 2])
    }
}

/// What follows the linear map of a `Dense` layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Post {
    /// Plain linear output with bias.
    Linear,
    /// LayerNorm (no bias), no activation (the GRU's gates).
    Norm,
    /// LayerNorm (no bias) and SiLU.
    NormSilu,
}

/// `y = post(x W^T [+ b])` with `W: [out, in]`.
pub struct Dense {
    pub weight: Tensor,
    bias: Option<Tensor>,
    norm: Option<LayerNorm>,
    silu: bool,
}

impl Dense {
    pub fn new(
        init: &mut Init,
        name: &str,
        inputs: i64,
        outputs: i64,
        post: Post,
        weight_init: WeightInit,
        scale: f64,
    ) -> Dense {
        let mut init = init.sub(name);
        let weight = init.weight(
            "weight",
            &[outputs, inputs],
            inputs,
            outputs,
            weight_init,
            scale,
        );
        let (bias, norm) = match post {
            Post::Linear => (Some(init.zeros("bias", &[outputs])), None),
            Post::Norm | Post::NormSilu => (None, Some(LayerNorm::new(&mut init, outputs))),
        };
        Dense {
            weight,
            bias,
            norm,
            silu: post == Post::NormSilu,
        }
    }

    pub fn outputs(&self) -> i64 {
        self.weight.size()[0]
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.finish(&x.linear(&self.weight, self.bias.as_ref()))
    }

    /// `x W[:, start .. start + len]^T`: the contribution of one slice of a concatenated
    /// input, without building the concatenation (bias and post not applied).
    pub fn project(&self, x: &Tensor, start: i64, len: i64) -> Tensor {
        x.matmul(&self.weight.narrow(1, start, len).tr())
    }

    /// Applies the norm and activation to a pre-activation (`forward`'s linear map, or a sum
    /// of `project` parts: split inputs are only used on normed layers, which have no bias).
    pub fn finish(&self, pre: &Tensor) -> Tensor {
        let mut x = match &self.norm {
            Some(norm) => norm.forward(pre),
            None => pre.shallow_clone(),
        };
        if self.silu {
            x = x.silu();
        }
        x
    }
}

/// `layers` hidden `Dense` layers of `units` with LayerNorm and SiLU.
pub struct Mlp {
    layers: Vec<Dense>,
}

impl Mlp {
    pub fn new(init: &mut Init, inputs: i64, layers: usize, units: i64) -> Mlp {
        let mut size = inputs;
        let layers = (0..layers)
            .map(|i| {
                let layer = Dense::new(
                    init,
                    &format!("h{i}"),
                    size,
                    units,
                    Post::NormSilu,
                    WeightInit::Normal,
                    1.0,
                );
                size = units;
                layer
            })
            .collect();
        Mlp { layers }
    }

    /// Width of the output (the input width when there are no layers).
    pub fn outputs(&self, inputs: i64) -> i64 {
        self.layers.last().map_or(inputs, Dense::outputs)
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.layers
            .iter()
            .fold(x.shallow_clone(), |x, layer| layer.forward(&x))
    }

    /// Prepares `tail` (`[N, G]`), the input columns `start .. start + G`, to be shared by
    /// many inputs `[head, tail]` (`forward_shared`): the first layer's share of it is
    /// computed here, once.
    pub fn share_tail(&self, tail: &Tensor, start: i64) -> SharedTail {
        let len = *tail.size().last().expect("a tail has a feature axis");
        SharedTail {
            tail: tail.shallow_clone(),
            start,
            pre: self
                .layers
                .first()
                .map(|first| first.project(tail, start, len)),
        }
    }

    /// `forward(cat([head, tail], -1))` for `head` `[.., N, F]` and a `tail` shared along
    /// `head`'s leading axes (a goal held over a block of states). The hidden layers are
    /// normed and have no bias, so this is `forward` up to the order of summation in the
    /// first layer, without building the concatenation or multiplying `tail` again per row.
    pub fn forward_shared(&self, head: &Tensor, tail: &SharedTail) -> Tensor {
        let f = *head.size().last().expect("a head has a feature axis");
        assert_eq!(
            f, tail.start,
            "the head's width must be the column at which the shared tail starts"
        );
        match (self.layers.split_first(), &tail.pre) {
            (Some((first, rest)), Some(tail_pre)) => {
                let pre = first.project(head, 0, f) + tail_pre;
                rest.iter()
                    .fold(first.finish(&pre), |x, layer| layer.forward(&x))
            }
            _ => {
                let mut shape = head.size();
                *shape.last_mut().expect("a head has a feature axis") =
                    *tail.tail.size().last().expect("a tail has a feature axis");
                let tail = tail.tail.expand(shape.as_slice(), false);
                self.forward(&Tensor::cat(&[head, &tail], -1))
            }
        }
    }
}

/// An input part shared by many inputs of one `Mlp` (see `Mlp::share_tail`).
pub struct SharedTail {
    tail: Tensor,
    /// The input column at which `tail` starts: the width `forward_shared`'s head must have.
    start: i64,
    /// `[N, units]`: the first layer's share of `tail` (none for an MLP without layers).
    pre: Option<Tensor>,
}

/// Stride-2 stages that take `size` down to 4x4.
pub fn conv_stages(size: usize) -> usize {
    (size.trailing_zeros() - 2) as usize
}

/// 4x4 stride-2 convolutions, channels `depth * 2^i`, each followed by channel LayerNorm and
/// SiLU (no bias), down to 4x4; the output is flattened in HWC order.
pub struct ConvEncoder {
    stages: Vec<(Tensor, LayerNorm)>,
    out_size: i64,
}

impl ConvEncoder {
    pub fn new(init: &mut Init, image_size: usize, channels: i64, depth: i64) -> ConvEncoder {
        let mut inputs = channels;
        let mut stages = Vec::new();
        for i in 0..conv_stages(image_size) {
            let out = depth << i;
            let mut stage = init.sub(&format!("conv{i}"));
            let weight = stage.weight(
                "weight",
                &[out, inputs, 4, 4],
                16 * inputs,
                16 * out,
                WeightInit::Normal,
                1.0,
            );
            let norm = LayerNorm::new(&mut stage, out);
            stages.push((weight, norm));
            inputs = out;
        }
        ConvEncoder {
            stages,
            out_size: inputs * 16,
        }
    }

    /// Flattened embedding size.
    pub fn outputs(&self) -> i64 {
        self.out_size
    }

    /// `[N, H, W, C]` floats in [-0.5, 0.5] -> `[N, outputs]`.
    pub fn forward(&self, image_nhwc: &Tensor) -> Tensor {
        let mut x = image_nhwc.permute([0, 3, 1, 2]);
        for (weight, norm) in &self.stages {
            x = x.conv2d(weight, None::<&Tensor>, [2, 2], [1, 1], [1, 1], 1);
            x = norm.forward_channels(&x).silu();
        }
        x.permute([0, 2, 3, 1]).flatten(1, -1)
    }
}

/// A linear map to 4x4 x `depth * 2^(stages-1)`, then 4x4 stride-2 transposed convolutions
/// halving the channels (channel LayerNorm + SiLU) up to the image; the last one has a bias
/// and no norm, and the output is shifted by +0.5 (images in [0, 1]).
pub struct ConvDecoder {
    input: Dense,
    stages: Vec<(Tensor, Option<LayerNorm>, Option<Tensor>)>,
    base_depth: i64,
}

impl ConvDecoder {
    pub fn new(
        init: &mut Init,
        inputs: i64,
        image_size: usize,
        channels: i64,
        depth: i64,
    ) -> ConvDecoder {
        let stages = conv_stages(image_size);
        let base_depth = depth << (stages - 1);
        let input = Dense::new(
            init,
            "input",
            inputs,
            16 * base_depth,
            Post::Linear,
            WeightInit::Uniform,
            1.0,
        );
        let mut d = base_depth;
        let mut convs = Vec::new();
        for i in 0..stages {
            let last = i == stages - 1;
            let out = if last { channels } else { d / 2 };
            let mut stage = init.sub(&format!("deconv{i}"));
            let weight_init = if last {
                WeightInit::Uniform
            } else {
                WeightInit::Normal
            };
            // Transposed-conv weights are [in, out, kh, kw] in torch.
            let weight = stage.weight(
                "weight",
                &[d, out, 4, 4],
                16 * out,
                16 * d,
                weight_init,
                1.0,
            );
            let (norm, bias) = if last {
                (None, Some(stage.zeros("bias", &[out])))
            } else {
                (Some(LayerNorm::new(&mut stage, out)), None)
            };
            convs.push((weight, norm, bias));
            d = out;
        }
        ConvDecoder {
            input,
            stages: convs,
            base_depth,
        }
    }

    /// `[N, inputs]` -> `[N, H, W, C]` image means.
    pub fn forward(&self, feat: &Tensor) -> Tensor {
        self.forward_centred(feat) + 0.5
    }

    /// `forward` - 0.5 (the output of the last transposed convolution), for a loss against
    /// images centred on 0.
    pub fn forward_centred(&self, feat: &Tensor) -> Tensor {
        let n = feat.size()[0];
        let mut x = self
            .input
            .forward(feat)
            .view([n, 4, 4, self.base_depth])
            .permute([0, 3, 1, 2]);
        for (weight, norm, bias) in &self.stages {
            x = x.conv_transpose2d(weight, bias.as_ref(), [2, 2], [1, 1], [0, 0], 1, [1, 1]);
            if let Some(norm) = norm {
                x = norm.forward_channels(&x).silu();
            }
        }
        x.permute([0, 2, 3, 1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Noise;
    use crate::params::ParamSet;
    use tch::{Device, Kind};

    #[test]
    fn encoder_and_decoder_mirror_each_other_on_64x64() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(0);
        let mut init = Init::new(&mut params, &mut noise, Device::Cpu);
        let encoder = ConvEncoder::new(&mut init.sub("enc"), 64, 3, 8);
        assert_eq!(encoder.outputs(), 4 * 4 * 64);
        let decoder = ConvDecoder::new(&mut init.sub("dec"), 32, 64, 3, 8);
        let image = Tensor::rand([2, 64, 64, 3], (Kind::Float, Device::Cpu)) - 0.5;
        assert_eq!(encoder.forward(&image).size(), [2, 1024]);
        let out = decoder.forward(&Tensor::zeros([5, 32], (Kind::Float, Device::Cpu)));
        assert_eq!(out.size(), [5, 64, 64, 3]);
        let names: Vec<_> = params
            .named()
            .iter()
            .map(|(n, t)| (n.clone(), t.size()))
            .collect();
        assert_eq!(names[0], ("enc/conv0/weight".to_string(), vec![8, 3, 4, 4]));
        assert!(names
            .iter()
            .any(|(n, s)| n == "dec/deconv3/weight" && *s == vec![8, 3, 4, 4]));
    }

    #[test]
    fn split_projection_equals_the_concatenated_input() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(1);
        let mut init = Init::new(&mut params, &mut noise, Device::Cpu);
        let layer = Dense::new(
            &mut init,
            "l",
            5,
            4,
            Post::NormSilu,
            WeightInit::Normal,
            1.0,
        );
        let a = Tensor::rand([3, 2], (Kind::Float, Device::Cpu));
        let b = Tensor::rand([3, 3], (Kind::Float, Device::Cpu));
        let full = layer.forward(&Tensor::cat(&[&a, &b], -1));
        let split = layer.finish(&(layer.project(&a, 0, 2) + layer.project(&b, 2, 3)));
        assert!((full - split).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn a_shared_tail_gives_the_concatenated_inputs_outputs_and_gradients() {
        for layers in [2, 0] {
            let mut params = ParamSet::default();
            let mut noise = Noise::for_init(2);
            let mut init = Init::new(&mut params, &mut noise, Device::Cpu);
            let mlp = Mlp::new(&mut init, 7, layers, 6);
            // Four steps of three trajectories, one goal per trajectory for all four steps.
            let head = Tensor::randn([4, 3, 5], (Kind::Float, Device::Cpu));
            let tail = Tensor::randn([3, 2], (Kind::Float, Device::Cpu));
            let tiled = tail.unsqueeze(0).expand([4, -1, -1], false);
            let full = mlp.forward(&Tensor::cat(&[&head, &tiled], -1));
            let shared = mlp.forward_shared(&head, &mlp.share_tail(&tail, 5));
            assert_eq!(shared.size(), [4, 3, mlp.outputs(7)]);
            let gap = (&full - &shared).abs().max().double_value(&[]);
            assert!(gap < 1e-5, "{layers} layers: outputs differ by {gap}");
            if layers == 0 {
                continue;
            }
            // The same gradient reaches every weight, the tail's columns included.
            let weights = params.tensors();
            let grads = |out: &Tensor| {
                Tensor::run_backward(&[(out * out).sum(Kind::Float)], &weights, false, false)
            };
            for (a, b) in grads(&full).iter().zip(grads(&shared).iter()) {
                let gap = (a - b).abs().max().double_value(&[]);
                assert!(gap < 1e-4, "gradients differ by {gap}");
            }
            // A tail that differs per trajectory changes each trajectory's outputs only.
            let other = tail.copy();
            let _ = other.get(1).fill_(3.0);
            let moved = mlp.forward_shared(&head, &mlp.share_tail(&other, 5));
            let per_traj = (&moved - &shared).abs().amax([0, 2], false).flatten(0, -1);
            let per_traj = Vec::<f32>::try_from(per_traj).unwrap();
            assert_eq!(per_traj[0], 0.0);
            assert!(per_traj[1] > 1e-3, "{per_traj:?}");
            assert_eq!(per_traj[2], 0.0);
        }
    }

    #[test]
    #[should_panic(expected = "the head's width must be the column at which the shared tail")]
    fn a_shared_tail_refuses_a_head_narrower_than_its_start_column() {
        let mut params = ParamSet::default();
        let mut noise = Noise::for_init(2);
        let mut init = Init::new(&mut params, &mut noise, Device::Cpu);
        let mlp = Mlp::new(&mut init, 7, 2, 6);
        let tail = mlp.share_tail(&Tensor::randn([3, 2], (Kind::Float, Device::Cpu)), 5);
        // A 4-wide head would meet the tail's weights at the wrong columns.
        let _ = mlp.forward_shared(&Tensor::randn([4, 3, 4], (Kind::Float, Device::Cpu)), &tail);
    }
}
