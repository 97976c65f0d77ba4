//! libtorch operations over tensor lists that tch does not bind, through the C++ shim in
//! `csrc/fused_ops.cpp` (compiled by `build.rs` against the venv's libtorch headers).
//!
//! One call replaces a loop of small per-tensor operations: on a CPU each small operation
//! costs microseconds of dispatch and thread start-up, and on a GPU each is a kernel launch.

use std::ffi::{c_char, c_int, c_void, CStr};

use tch::Tensor;

use crate::optim::Step;

extern "C" {
    fn hrl_fused_adam_step(
        params: *const *const c_void,
        grads: *const *const c_void,
        exp_avgs: *const *const c_void,
        exp_avg_sqs: *const *const c_void,
        n: usize,
        steps: *const c_void,
        lr: f64,
        beta1: f64,
        beta2: f64,
        eps: f64,
        clip: f64,
        grad_norm: *const c_void,
        applied: *const c_void,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
}

/// Settings of one Adam step.
#[derive(Debug, Clone, Copy)]
pub struct AdamStep {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Global-norm clip; 0 or below: none.
    pub clip: f64,
}

fn pointers(tensors: &[Tensor]) -> Vec<*const c_void> {
    tensors
        .iter()
        .map(|t| t.as_ptr() as *const c_void)
        .collect()
}

/// One clipped Adam update of `params` in place with libtorch's fused kernel
/// (`torch._fused_adam_`), the moments `m` and `v` updated in place too. `grads` are scaled
/// in place when clipped. All lists have the same length, and matching tensors the same
/// shape, dtype and device. `steps` (a float64 scalar on that device) counts the updates
/// applied: it is incremented on the device when this one is, and its new value is the
/// bias-correction step. Nothing waits for the device, so on a GPU the host runs ahead.
///
/// Panics if libtorch refuses the tensors (a programming error, as with tch's own
/// operations), with libtorch's message.
pub fn adam_step(
    params: &[Tensor],
    grads: &[Tensor],
    m: &[Tensor],
    v: &[Tensor],
    steps: &Tensor,
    s: AdamStep,
) -> Step {
    let n = params.len();
    assert!(
        grads.len() == n && m.len() == n && v.len() == n,
        "adam_step: {n} params but {} grads, {} first and {} second moments",
        grads.len(),
        m.len(),
        v.len()
    );
    let device = steps.device();
    let grad_norm = Tensor::zeros([], (tch::Kind::Float, device));
    let applied = Tensor::zeros([], (tch::Kind::Bool, device));
    let (p, g, m, v) = (pointers(params), pointers(grads), pointers(m), pointers(v));
    let mut err = vec![0 as c_char; 1024];
    // SAFETY: every pointer is a live `torch::Tensor*` owned by the slices and tensors
    // borrowed for this call; the shim copies the handles, catches every C++ exception and
    // writes at most `err.len()` bytes (NUL-terminated) into `err`.
    let status = unsafe {
        hrl_fused_adam_step(
            p.as_ptr(),
            g.as_ptr(),
            m.as_ptr(),
            v.as_ptr(),
            n,
            steps.as_ptr() as *const c_void,
            s.lr,
            s.beta1,
            s.beta2,
            s.eps,
            s.clip,
            grad_norm.as_ptr() as *const c_void,
            applied.as_ptr() as *const c_void,
            err.as_mut_ptr(),
            err.len(),
        )
    };
    check(status, &err, "fused Adam step");
    Step { grad_norm, applied }
}

extern "C" {
    fn hrl_autocast_enter(
        device_type: c_int,
        enabled: c_int,
        prev_enabled: *mut c_int,
        prev_dtype: *mut c_int,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn hrl_autocast_exit(
        device_type: c_int,
        prev_enabled: c_int,
        prev_dtype: c_int,
        err: *mut c_char,
        err_len: usize,
    ) -> c_int;
    fn hrl_autocast_is_enabled(device_type: c_int) -> c_int;
}

fn device_type(device: tch::Device) -> c_int {
    match device {
        tch::Device::Cuda(_) => 1,
        _ => 0,
    }
}

fn check(status: c_int, err: &[c_char], what: &str) {
    if status != 0 {
        // SAFETY: the shim NUL-terminated the message inside `err`.
        let message = unsafe { CStr::from_ptr(err.as_ptr()) };
        panic!("{what} refused by libtorch: {}", message.to_string_lossy());
    }
}

/// A region of this thread in which libtorch's autocast is on (bfloat16) or off for one
/// device type, as `torch.autocast(..., dtype=torch.bfloat16, enabled=...)`: matrix
/// multiplications and convolutions run in bfloat16, while norms, softmaxes, reductions and
/// losses stay float32 (libtorch's autocast op lists). The previous state comes back on drop.
pub struct Autocast {
    device_type: c_int,
    prev_enabled: c_int,
    prev_dtype: c_int,
}

impl Autocast {
    /// Enters a bfloat16 autocast region for `device`'s type (`enabled`), or a region with
    /// autocast off (`!enabled`, e.g. around a backward pass inside an autocast region).
    pub fn enter(device: tch::Device, enabled: bool) -> Autocast {
        let device_type = device_type(device);
        let (mut prev_enabled, mut prev_dtype) = (0, 0);
        let mut err = vec![0 as c_char; 1024];
        // SAFETY: plain integers out; the shim writes at most `err.len()` bytes into `err`.
        let status = unsafe {
            hrl_autocast_enter(
                device_type,
                c_int::from(enabled),
                &mut prev_enabled,
                &mut prev_dtype,
                err.as_mut_ptr(),
                err.len(),
            )
        };
        check(status, &err, "entering autocast");
        Autocast {
            device_type,
            prev_enabled,
            prev_dtype,
        }
    }

    /// Whether autocast is on for `device`'s type on this thread.
    pub fn is_enabled(device: tch::Device) -> bool {
        // SAFETY: reads thread-local state only.
        unsafe { hrl_autocast_is_enabled(device_type(device)) != 0 }
    }
}

impl Drop for Autocast {
    fn drop(&mut self) {
        let mut err = vec![0 as c_char; 1024];
        // SAFETY: as in `enter`.
        let status = unsafe {
            hrl_autocast_exit(
                self.device_type,
                self.prev_enabled,
                self.prev_dtype,
                err.as_mut_ptr(),
                err.len(),
            )
        };
        check(status, &err, "leaving autocast");
    }
}
