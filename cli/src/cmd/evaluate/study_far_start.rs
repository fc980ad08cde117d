//! `--sections far-start`: convergence from far starts on the shipped sample stack
//! (`--psf-stack`, truth `--truth`): the manifest's nominal C0, focus offset and gain set to
//! every corner of +-30 % / +-1 D / +-20 % around the truth, fitted with each start strategy.
//! Writes `far_start.md` (the committed copy is `measurements/studies/far_start.md`). In quick
//! mode one corner with the coarse start.

use super::studies::{out, pick};
use super::{Ctx, StudyOut};
use anyhow::{Context, Result};
use std::sync::Arc;
use svaf_calib::fit::{fit_stack, prepare, FitOptions, PreparedStack, StartKind};
use svaf_model::SystemParams;

/// One fit from a far start: a table row.
fn row(
    o: &mut String,
    base: &PreparedStack,
    opts: &FitOptions,
    tsys: &SystemParams,
    label: &str,
    (fc, doff, fg): (f64, f64, f64),
) {
    let mut s = base.clone();
    s.manifest.optics.c0_m2 = tsys.c0_m2 * fc;
    s.manifest.optics.focus_offset_d = Some(tsys.focus_offset_d + doff);
    s.manifest.optics.focus_gain_d_per_cpx = Some(tsys.focus_gain_d_per_cpx * fg);
    let t = std::time::Instant::now();
    let r = match fit_stack(s, opts, Arc::new(|_, _| {})) {
        Ok(r) => r,
        Err(e) => {
            out!(o, "| {label} | x{fc} | {doff:+} D | x{fg} | error: {e} |");
            return;
        }
    };
    let z = |n: &str, t: f64| {
        r.names
            .iter()
            .position(|x| x == n)
            .map_or(f64::NAN, |k| (r.values[k] - t) / r.sigma[k])
    };
    let zs = [
        z("c0_m2", tsys.c0_m2),
        z("focus_offset_d", tsys.focus_offset_d),
        z("focus_gain_d_per_cpx", tsys.focus_gain_d_per_cpx),
    ];
    let ok = r.chi2_dof < 1.2 && zs.iter().all(|z| z.abs() < 3.0);
    out!(
        o,
        "| {label} | x{fc} | {doff:+} D | x{fg} | {} | {:.3} | {:+.2} | {:+.2} | {:+.2} | {} | {:.2} |",
        if ok { "yes" } else { "no" },
        r.chi2_dof,
        zs[0],
        zs[1],
        zs[2],
        r.iterations,
        t.elapsed().as_secs_f64()
    );
}

/// Run the study (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let dir = &ctx.studies.psf_stack;
    let truth = svaf_calib::simulate::Truth::load(&ctx.truth)
        .with_context(|| format!("reading {}", ctx.truth.display()))?;
    let (tsys, _) = truth.system()?;
    let base_opts = FitOptions {
        noll: (5..=11).collect(),
        max_evals: 500,
        ..Default::default()
    };
    let base = prepare(dir, &base_opts).with_context(|| format!("preparing {}", dir.display()))?;
    let mut o = String::new();
    out!(o, "# Far starts on the shipped PSF stack\n");
    out!(
        o,
        "Reproduce: `svaf-calib evaluate --sections far-start --out DIR` (about 2 min)."
    );
    out!(o, "Nominal values in the manifest set to each corner of +-30 % in C0, +-1 D in the focus offset and +-20 % in the gain around the truth; Zernike 5-11, aberrations start at zero. \"converged\": chi2/dof < 1.2 and C0, offset and gain within 3 sigma of the truth.\n");
    out!(o, "| start | C0 | offset | gain | converged | chi2/dof | C0 err/sigma | offset err/sigma | gain err/sigma | iterations | time s |");
    out!(
        o,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    let starts = [
        (StartKind::Coarse, "coarse"),
        (StartKind::Nominal, "nominal"),
        (StartKind::Global, "global"),
    ];
    let starts = pick(ctx.quick, &starts);
    for (k, (start, label)) in starts.iter().enumerate() {
        ctx.progress(
            k as f64 / starts.len() as f64,
            &format!("far-start: {label}"),
        );
        for fc in pick(ctx.quick, &[0.7, 1.3]) {
            for doff in pick(ctx.quick, &[-1.0, 1.0]) {
                for fg in pick(ctx.quick, &[0.8, 1.2]) {
                    let opts = FitOptions {
                        start: *start,
                        ..base_opts.clone()
                    };
                    row(&mut o, &base, &opts, &tsys, label, (fc, doff, fg));
                }
            }
        }
    }
    Ok(StudyOut {
        title: "Calibration from far starts".into(),
        intro: format!(
            "Every corner of +-30 % C0, +-1 D offset, +-20 % gain around the truth of {}, \
             fitted from the coarse, nominal and global starts; the committed copy is \
             `measurements/studies/far_start.md`.",
            dir.display()
        ),
        files: vec![("far_start.md".into(), o.into_bytes())],
        seconds: 0.0,
    })
}
