//! Where the shipped files (`params/`, `models/`) are found at run time.
//!
//! Nothing is resolved through the build directory, so an installed binary
//! (`cargo install --path sitl`) works from any checkout: `--root DIR`, else
//! `WRENCHPILOT_ROOT`, else the working directory or the nearest of its
//! ancestors that holds `params/airframes/quad_x.toml` (as cargo finds
//! `Cargo.toml`). The search runs only when a default is needed, so a
//! command given every file never looks.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

/// The file that marks a wrenchpilot checkout.
const MARKER: &str = "params/airframes/quad_x.toml";

/// The environment variable that names the checkout.
pub const ROOT_ENV: &str = "WRENCHPILOT_ROOT";

/// A lazily found checkout root.
#[derive(Debug, Clone)]
pub struct Shipped {
    flag: Option<PathBuf>,
}

impl Shipped {
    pub fn new(flag: Option<PathBuf>) -> Self {
        Shipped { flag }
    }

    /// The checkout root, found as the module docs say.
    pub fn root(&self) -> Result<PathBuf> {
        if let Some(dir) = &self.flag {
            return checked(dir, "--root");
        }
        if let Some(dir) = std::env::var_os(ROOT_ENV) {
            return checked(Path::new(&dir), ROOT_ENV);
        }
        let cwd = std::env::current_dir()?;
        match cwd.ancestors().find(|d| d.join(MARKER).is_file()) {
            Some(d) => Ok(d.to_path_buf()),
            None => bail!(
                "no shipped files: neither {} nor any directory above it holds {MARKER}; \
                 run from the wrenchpilot checkout, or give --root DIR (or {ROOT_ENV}), \
                 or name the files with their flags",
                cwd.display()
            ),
        }
    }

    /// A shipped file or directory, `rel` below the root.
    pub fn path(&self, rel: &str) -> Result<PathBuf> {
        Ok(self.root()?.join(rel))
    }

    /// `given` if set, else the shipped `rel`.
    pub fn or(&self, given: &Option<PathBuf>, rel: &str) -> Result<PathBuf> {
        match given {
            Some(p) => Ok(p.clone()),
            None => self.path(rel),
        }
    }
}

fn checked(dir: &Path, from: &str) -> Result<PathBuf> {
    if !dir.join(MARKER).is_file() {
        bail!(
            "{from} {}: not a wrenchpilot checkout (no {MARKER} in it)",
            dir.display()
        );
    }
    Ok(dir.to_path_buf())
}
