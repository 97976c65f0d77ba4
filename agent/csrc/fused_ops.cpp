// Fused tensor operations that libtorch has but tch does not bind (ops over tensor lists).
// Called from `src/fused.rs`; every function catches libtorch's exceptions and returns a
// status with the message, so no C++ exception crosses into Rust.

#include <ATen/ATen.h>
#include <ATen/autocast_mode.h>
#include <c10/core/GradMode.h>

#include <array>
#include <cmath>
#include <cstring>
#include <exception>
#include <utility>
#include <vector>

namespace {

std::vector<at::Tensor> gather(const at::Tensor* const* tensors, size_t n) {
    std::vector<at::Tensor> out;
    out.reserve(n);
    for (size_t i = 0; i < n; ++i) out.push_back(*tensors[i]);
    return out;
}

void write_error(const char* what, char* err, size_t err_len) {
    if (err_len == 0) return;
    std::strncpy(err, what, err_len - 1);
    err[err_len - 1] = '\0';
}

}  // namespace

extern "C" {

// One Adam step over a list of parameters with global-norm clipping, as `optim.rs` writes it
// out, without reading anything back to the host (on a GPU nothing here waits for the
// device): the global norm of `grads` is written into the scalar tensor `grad_norm` and
// whether it was finite into `applied` (bool). When it is not finite, `_fused_adam_` is told
// so through its `found_inf` argument and changes nothing, and the step count `steps` (a
// float64 scalar tensor on the parameters' device: updates applied so far) stays; otherwise
// the gradients are scaled in place to norm `clip` when above it (`clip <= 0`: no clipping),
// `steps` is incremented, and libtorch's fused Adam kernel updates `params`, `exp_avgs` and
// `exp_avg_sqs` in place at bias-correction step `steps`. Returns 0, or -1 with a message in
// `err` if libtorch refused.
int hrl_fused_adam_step(const at::Tensor* const* params, const at::Tensor* const* grads,
                        const at::Tensor* const* exp_avgs, const at::Tensor* const* exp_avg_sqs,
                        size_t n, const at::Tensor* steps, double lr, double beta1, double beta2,
                        double eps, double clip, const at::Tensor* grad_norm,
                        const at::Tensor* applied, char* err, size_t err_len) {
    try {
        c10::AutoGradMode no_grad(false);
        auto p = gather(params, n);
        auto g = gather(grads, n);
        auto m = gather(exp_avgs, n);
        auto v = gather(exp_avg_sqs, n);
        if (n == 0) {
            grad_norm->zero_();
            applied->fill_(true);
            return 0;
        }
        // libtorch's fused CPU kernel walks each tensor's memory in order, so every tensor
        // must be contiguous: a convolution's weight gradient from `autograd::grad` comes
        // channels-last.
        for (auto& grad : g) {
            if (!grad.is_contiguous()) grad = grad.contiguous();
        }
        auto norms = at::_foreach_norm(g, 2);
        auto norm = at::stack(norms).square().sum().sqrt();
        auto finite = at::isfinite(norm);
        auto found_inf = at::logical_not(finite).to(at::kFloat);
        if (clip > 0.0) {
            // clip / norm where the norm is above the clip, else exactly 1 (an unclipped
            // gradient is multiplied by 1: unchanged). A non-finite norm is skipped below.
            auto coef = at::where(norm > clip, at::full_like(norm, clip) / norm, at::ones_like(norm));
            at::_foreach_mul_(g, coef);
        }
        steps->add_(finite.to(steps->scalar_type()));
        auto step_t = steps->to(p[0].options().dtype(at::kFloat));
        std::vector<at::Tensor> step_list(n, step_t);
        // A parameter or moment that is not contiguous is updated through contiguous copies,
        // copied back afterwards.
        std::vector<std::pair<size_t, std::array<at::Tensor, 3>>> copied;
        for (size_t i = 0; i < n; ++i) {
            if (!p[i].is_contiguous() || !m[i].is_contiguous() || !v[i].is_contiguous()) {
                copied.push_back({i, {p[i], m[i], v[i]}});
                p[i] = p[i].contiguous();
                m[i] = m[i].contiguous();
                v[i] = v[i].contiguous();
            }
        }
        at::_fused_adam_(p, g, m, v, {}, step_list, lr, beta1, beta2, /*weight_decay=*/0.0, eps,
                         /*amsgrad=*/false, /*maximize=*/false, /*grad_scale=*/c10::nullopt,
                         /*found_inf=*/found_inf);
        for (auto& [i, originals] : copied) {
            originals[0].copy_(p[i]);
            originals[1].copy_(m[i]);
            originals[2].copy_(v[i]);
        }
        grad_norm->copy_(norm);
        applied->copy_(finite);
        return 0;
    } catch (const std::exception& e) {
        write_error(e.what(), err, err_len);
        return -1;
    }
}

// Enters an autocast (mixed precision) region on `device_type` (0: CPU, 1: CUDA) in bfloat16
// (`enabled` 1), or a region with autocast off (`enabled` 0), as `torch.autocast(device_type,
// torch.bfloat16, enabled=...)` enters it: the previous state is written to `prev_enabled`
// and `prev_dtype` for `hrl_autocast_exit`.
int hrl_autocast_enter(int device_type, int enabled, int* prev_enabled, int* prev_dtype, char* err,
                       size_t err_len) {
    try {
        auto device = device_type == 1 ? at::kCUDA : at::kCPU;
        *prev_enabled = at::autocast::is_autocast_enabled(device) ? 1 : 0;
        *prev_dtype = static_cast<int>(at::autocast::get_autocast_dtype(device));
        at::autocast::set_autocast_enabled(device, enabled != 0);
        at::autocast::set_autocast_dtype(device, at::kBFloat16);
        at::autocast::increment_nesting();
        return 0;
    } catch (const std::exception& e) {
        write_error(e.what(), err, err_len);
        return -1;
    }
}

// Leaves what `hrl_autocast_enter` entered: the cast cache is cleared when the outermost
// region ends, and the previous state comes back.
int hrl_autocast_exit(int device_type, int prev_enabled, int prev_dtype, char* err,
                      size_t err_len) {
    try {
        auto device = device_type == 1 ? at::kCUDA : at::kCPU;
        if (at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
        at::autocast::set_autocast_enabled(device, prev_enabled != 0);
        at::autocast::set_autocast_dtype(device, static_cast<at::ScalarType>(prev_dtype));
        return 0;
    } catch (const std::exception& e) {
        write_error(e.what(), err, err_len);
        return -1;
    }
}

// Whether autocast is on for `device_type` (0: CPU, 1: CUDA) on this thread.
int hrl_autocast_is_enabled(int device_type) {
    return at::autocast::is_autocast_enabled(device_type == 1 ? at::kCUDA : at::kCPU) ? 1 : 0;
}

}  // extern "C"
