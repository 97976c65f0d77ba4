//! Making `hrl_envs` importable inside the embedded interpreter.
//!
//! `hrl_envs` is not pip-installed (the venv is shared by every clone on a machine); its
//! directory is put on `sys.path` instead: `$HRL_ENVS_PATH` (set by `make setup` in
//! `.cargo/config.toml`), else the `envs/` directory of the source tree this crate was built
//! from. `MUJOCO_GL` defaults to `egl` (headless) before mujoco is first imported.
//!
//! An embedded interpreter does not know it belongs to a venv (it reads `pyvenv.cfg` only
//! when started as the venv's `python`), so the venv's site-packages are added explicitly:
//! the venv of `$VIRTUAL_ENV`, else of `$PYO3_PYTHON`, else of the `PYO3_PYTHON` this crate
//! was built with.

use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use pyo3::types::PyModule;

use crate::EnvError;

/// The directory that holds the `hrl_envs` package.
fn envs_dir() -> String {
    std::env::var("HRL_ENVS_PATH")
        .unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../envs").to_string())
}

/// The venv whose packages (torch, dm_control, mujoco, numpy) the interpreter must see.
fn venv_root() -> Option<PathBuf> {
    if let Ok(venv) = std::env::var("VIRTUAL_ENV") {
        return Some(PathBuf::from(venv));
    }
    let python = std::env::var("PYO3_PYTHON")
        .ok()
        .or_else(|| option_env!("PYO3_PYTHON").map(str::to_string))?;
    // <venv>/bin/python -> <venv>
    Path::new(&python).parent()?.parent().map(Path::to_path_buf)
}

/// Imports `hrl_envs`, first adding its directory to `sys.path` (once).
pub fn import_hrl_envs(py: Python<'_>) -> Result<Bound<'_, PyModule>, EnvError> {
    let setup = || -> PyResult<Bound<'_, PyModule>> {
        let os = py.import("os")?;
        os.getattr("environ")?
            .call_method1("setdefault", ("MUJOCO_GL", "egl"))?;
        let sys = py.import("sys")?;
        if let Some(venv) = venv_root() {
            let (major, minor): (u32, u32) = sys
                .getattr("version_info")?
                .get_item(0)?
                .extract::<u32>()
                .and_then(|m| {
                    Ok((
                        m,
                        sys.getattr("version_info")?.get_item(1)?.extract::<u32>()?,
                    ))
                })?;
            let site = venv.join(format!("lib/python{major}.{minor}/site-packages"));
            if site.is_dir() {
                py.import("site")?
                    .call_method1("addsitedir", (site.to_string_lossy(),))?;
            }
        }
        let path = sys.getattr("path")?;
        let dir = envs_dir();
        if !path.contains(&dir)? {
            path.call_method1("insert", (0, &dir))?;
        }
        py.import("hrl_envs")
    };
    setup().map_err(|e| EnvError::python(py, "import hrl_envs", e))
}
