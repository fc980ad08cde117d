//! Arguments shared by several subcommands.

use clap::Args;
use svaf_model::OpticsConfig;

/// Optical figures: the prototype's by default, each overridable (ranges: wavelength 100-20000
/// nm, focal lengths 1-10000 mm, C0 1e-6-1e3 m^2, radii 0.01-1000 mm, pitches 0.1-1000 um).
#[derive(Args, Debug, Clone)]
pub struct OpticsArgs {
    /// Design wavelength, nm.
    #[arg(long, default_value_t = 530.0, allow_hyphen_values = true)]
    pub wavelength_nm: f64,
    /// Relay focal length f0, mm.
    #[arg(long, default_value_t = 85.0, allow_hyphen_values = true)]
    pub relay_focal_mm: f64,
    /// Objective focal length, mm.
    #[arg(long, default_value_t = 40.0, allow_hyphen_values = true)]
    pub objective_focal_mm: f64,
    /// Cubic constant C0, m^2.
    #[arg(long, default_value_t = 1.9337e-2, allow_hyphen_values = true)]
    pub c0_m2: f64,
    /// Stop radius R2, mm.
    #[arg(long, default_value_t = 6.25, allow_hyphen_values = true)]
    pub stop_radius_mm: f64,
    /// CP1 clear-aperture radius R1 (imaged into P2), mm.
    #[arg(long, default_value_t = 6.25, allow_hyphen_values = true)]
    pub plate_aperture_radius_mm: f64,
    /// Sensor pixel pitch, um.
    #[arg(long, default_value_t = 3.72, allow_hyphen_values = true)]
    pub pixel_pitch_um: f64,
    /// SLM pixel pitch, um.
    #[arg(long, default_value_t = 3.74, allow_hyphen_values = true)]
    pub slm_pitch_um: f64,
}

impl OpticsArgs {
    /// The optics figures in SI units, validated.
    pub fn optics(&self) -> anyhow::Result<OpticsConfig> {
        use super::bounds::finite_in;
        finite_in("--wavelength-nm", self.wavelength_nm, 100.0, 20000.0, " nm")?;
        finite_in("--relay-focal-mm", self.relay_focal_mm, 1.0, 10000.0, " mm")?;
        finite_in(
            "--objective-focal-mm",
            self.objective_focal_mm,
            1.0,
            10000.0,
            " mm",
        )?;
        finite_in("--c0-m2", self.c0_m2, 1e-6, 1e3, " m^2")?;
        finite_in("--stop-radius-mm", self.stop_radius_mm, 0.01, 1000.0, " mm")?;
        finite_in(
            "--plate-aperture-radius-mm",
            self.plate_aperture_radius_mm,
            0.01,
            1000.0,
            " mm",
        )?;
        finite_in("--pixel-pitch-um", self.pixel_pitch_um, 0.1, 1000.0, " um")?;
        finite_in("--slm-pitch-um", self.slm_pitch_um, 0.1, 1000.0, " um")?;
        let o = OpticsConfig {
            wavelength_m: self.wavelength_nm * 1e-9,
            relay_focal_m: self.relay_focal_mm * 1e-3,
            objective_focal_m: self.objective_focal_mm * 1e-3,
            stop_radius_m: self.stop_radius_mm * 1e-3,
            plate_aperture_radius_m: self.plate_aperture_radius_mm * 1e-3,
            c0_m2: self.c0_m2,
            camera_pitch_m: self.pixel_pitch_um * 1e-6,
            slm_pitch_m: self.slm_pitch_um * 1e-6,
        };
        o.validate()?;
        Ok(o)
    }
}

/// The first Python that can import `modules` (e.g. `"cv2, numpy"`): the one named by the
/// environment variable `env_var`, then each of `candidates`, then `python3`. Benchmark peers
/// run in it; `hint` says how to make one.
///
/// Errors: none found (the message lists what was tried and the hint).
pub fn find_python(
    env_var: &str,
    candidates: &[&str],
    modules: &str,
    hint: &str,
) -> anyhow::Result<std::path::PathBuf> {
    let mut cands: Vec<std::path::PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os(env_var) {
        cands.push(p.into());
    }
    cands.extend(
        candidates
            .iter()
            .chain(&["python3"])
            .map(std::path::PathBuf::from),
    );
    for c in &cands {
        let ok = std::process::Command::new(c)
            .args(["-c", &format!("import {modules}")])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        if ok {
            return Ok(c.clone());
        }
    }
    anyhow::bail!("no Python that imports {modules} among {cands:?}: set {env_var} to one ({hint})")
}

/// Run `py script DIR` on a fresh scratch folder `DIR` (`svaf_bench_{tag}-PID-N`): `prepare`
/// writes the inputs there, `read` reads the script's outputs; the folder is removed
/// afterwards, whatever happened.
///
/// Errors: from `prepare` or `read`, the script not starting, or its non-zero exit (with its
/// stderr).
pub fn run_peer_script<T>(
    py: &std::path::Path,
    script: &str,
    tag: &str,
    prepare: impl FnOnce(&std::path::Path) -> anyhow::Result<()>,
    read: impl FnOnce(&std::path::Path) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    use anyhow::Context;
    let scratch = svaf_calib::publish::cleanup::ScratchDir::new(&format!("svaf_bench_{tag}"))?;
    let dir = scratch.path().to_path_buf();
    let res = (|| {
        prepare(&dir)?;
        let o = std::process::Command::new(py)
            .arg(script)
            .arg(&dir)
            .output()
            .with_context(|| format!("running {} {script}", py.display()))?;
        if !o.status.success() {
            anyhow::bail!(
                "{} {script} failed: {}",
                py.display(),
                String::from_utf8_lossy(&o.stderr)
            );
        }
        read(&dir)
    })();
    drop(scratch);
    res
}

/// The robot scene folder: `measurements/scenes/robot` of the repository this binary was built
/// from, else of the current folder.
pub fn robot_dir() -> Option<std::path::PathBuf> {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    [
        repo.join("measurements/scenes/robot"),
        std::path::PathBuf::from("measurements/scenes/robot"),
    ]
    .into_iter()
    .find(|p| p.join("texture.png").exists())
}
