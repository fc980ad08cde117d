//! The methods compared, listed once: CDAF (3- and 2-capture), the baselines (focal stack,
//! focal sweep, small aperture) and PDAF (`svaf_autofocus::pdaf`). Each entry yields a *curve*: one
//! result per number of photos (CDAF: every iteration; a baseline: its one setting).

use anyhow::Result;
use std::time::Instant;
use svaf_autofocus::baselines::{
    AifResult, AllInFocusMethod, FocalStack, FocalSweep, Setup, SmallAperture,
};
use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::pdaf::{self, DisparityGain, PdafParams};
use svaf_autofocus::simulator::SimConfig;
use svaf_autofocus::{Camera, Capture, GreyImage};

/// A camera wrapper that accumulates the time spent capturing (simulation, not the method).
pub struct TimedCamera<C> {
    pub inner: C,
    pub capture_seconds: f64,
}

impl<C: Camera> Camera for TimedCamera<C> {
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }
    fn working_range_d(&self) -> (f64, f64) {
        self.inner.working_range_d()
    }
    fn capture(&mut self, focus_map_d: &GreyImage) -> svaf_autofocus::Result<Capture> {
        let t = Instant::now();
        let c = self.inner.capture(focus_map_d);
        self.capture_seconds += t.elapsed().as_secs_f64();
        c
    }
    fn captures(&self) -> usize {
        self.inner.captures()
    }
}

/// One compared method.
pub enum Entry {
    /// Contrast search; `label` names the variant.
    Cdaf { label: String, params: CdafParams },
    /// Phase-detection loop (dual-pixel views); `label` names the setting.
    Pdaf { label: String, params: PdafParams },
    /// A baseline.
    Baseline(Box<dyn AllInFocusMethod>),
}

/// A curve and the method's own compute time (capture simulation excluded).
pub struct Curve {
    pub points: Vec<AifResult>,
    pub compute_seconds: f64,
}

impl Entry {
    pub fn label(&self) -> String {
        match self {
            Entry::Cdaf { label, .. } | Entry::Pdaf { label, .. } => label.clone(),
            Entry::Baseline(b) => b.name(),
        }
    }
    pub fn family(&self) -> String {
        match self {
            Entry::Cdaf { label, .. } | Entry::Pdaf { label, .. } => label.clone(),
            Entry::Baseline(b) => b.family().to_string(),
        }
    }
    pub fn curve(&self, setup: &Setup) -> Result<Curve> {
        match self {
            Entry::Cdaf { params, .. } => cdaf_curve(setup, params),
            Entry::Pdaf { params, .. } => pdaf_curve(setup, params),
            Entry::Baseline(b) => {
                let t = Instant::now();
                let r = b.run(setup)?;
                Ok(Curve {
                    points: vec![r],
                    compute_seconds: t.elapsed().as_secs_f64(),
                })
            }
        }
    }
}

/// CDAF on the setup's camera: every iteration's composite and depth.
pub fn cdaf_curve(setup: &Setup, params: &CdafParams) -> Result<Curve> {
    let mut cam = TimedCamera {
        inner: setup.camera()?,
        capture_seconds: 0.0,
    };
    let t = Instant::now();
    let out = cdaf::run(&mut cam, params)?;
    let compute = t.elapsed().as_secs_f64() - cam.capture_seconds;
    let mut points: Vec<AifResult> = out
        .history
        .iter()
        .map(|r| AifResult {
            all_in_focus: r.all_in_focus.clone(),
            captures: r.captures,
            depth_d: Some(r.depth_d.clone()),
        })
        .collect();
    if let Some(last) = points.last_mut() {
        // The final result includes the parabolic refinement and confidence fill.
        last.all_in_focus = out.all_in_focus.clone();
        last.depth_d = Some(out.depth_d.clone());
    }
    Ok(Curve {
        points,
        compute_seconds: compute,
    })
}

/// PDAF on the setup's camera with dual-pixel views: every step's capture and depth.
pub fn pdaf_curve(setup: &Setup, params: &PdafParams) -> Result<Curve> {
    let dual = Setup {
        config: SimConfig {
            dual_pixel: true,
            ..setup.config
        },
        ..setup.clone()
    };
    let mut cam = TimedCamera {
        inner: dual.camera()?,
        capture_seconds: 0.0,
    };
    let gain = DisparityGain::from_calibration(&setup.calib)?;
    let t = Instant::now();
    let out = pdaf::run(&mut cam, gain, params, None)?;
    let compute = t.elapsed().as_secs_f64() - cam.capture_seconds;
    // The all-in-focus image after step k is the photo step k took, at the focus map of step
    // k - 1 (the start focus for the first): the sum of the two dual-pixel views, which is the
    // full-pupil image (each view holds half the light; tested in the simulator).
    let points = out
        .history
        .iter()
        .map(|s| AifResult {
            all_in_focus: s.image.clone(),
            captures: s.captures,
            depth_d: Some(s.depth_d.clone()),
        })
        .collect();
    Ok(Curve {
        points,
        compute_seconds: compute,
    })
}

/// PDAF parameters of the comparison (superpixels scaled to the image area).
pub fn pdaf_params(w: usize, h: usize, quick: bool) -> PdafParams {
    let seg = ((w * h) as f64 / 256.0).round().clamp(16.0, 600.0) as usize;
    let mut p = PdafParams {
        max_captures: if quick { 3 } else { 4 },
        ..PdafParams::default()
    };
    p.regions.n_segments = seg;
    p
}

/// CDAF parameters of the comparison (superpixels scaled to the image area).
pub fn cdaf_params(variant: Variant, w: usize, h: usize, quick: bool) -> CdafParams {
    let seg = ((w * h) as f64 / 256.0).round().clamp(16.0, 600.0) as usize;
    CdafParams {
        variant,
        iterations: if quick { 3 } else { 5 },
        n_segments: seg,
        ..CdafParams::default()
    }
}

/// The methods of the all-in-focus comparison for an image of `w x h`.
pub fn comparison(w: usize, h: usize, quick: bool) -> Vec<Entry> {
    let mut v = vec![
        Entry::Pdaf {
            label: "PDAF".into(),
            params: pdaf_params(w, h, quick),
        },
        Entry::Cdaf {
            label: "CDAF 3-capture".into(),
            params: cdaf_params(Variant::ThreeCapture, w, h, quick),
        },
        Entry::Cdaf {
            label: "CDAF 2-capture".into(),
            params: cdaf_params(Variant::TwoCapture, w, h, quick),
        },
    ];
    let stacks: &[usize] = if quick { &[3, 5] } else { &[3, 5, 9, 15] };
    for &n in stacks {
        v.push(Entry::Baseline(Box::new(FocalStack {
            n,
            ..FocalStack::default()
        })));
    }
    v.push(Entry::Baseline(Box::new(FocalSweep {
        steps: if quick { 12 } else { 24 },
    })));
    v.push(Entry::Baseline(Box::new(SmallAperture::default())));
    v
}
