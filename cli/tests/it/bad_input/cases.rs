//! The corpus's command-line cases: every numeric flag of every subcommand with values out of
//! its range (NaN, infinities, negative, zero, huge), generated from one table per command.

use super::{cases_data, Case, Setup};

/// Every case of the corpus.
pub fn all() -> Vec<Case> {
    let mut v = flag_cases();
    v.extend(cases_data::all());
    v
}

/// A float flag and its bad values.
#[derive(Clone, Copy)]
struct Flag {
    flag: &'static str,
    bad: &'static [&'static str],
}

const NONFINITE: &[&str] = &["NaN", "inf", "-inf", "1e300"];
const POSITIVE: &[&str] = &["NaN", "inf", "-1", "0", "1e300"];
const SHARE: &[&str] = &["NaN", "0", "1", "1.5", "-0.5"];

const OPTICS: &[Flag] = &[
    Flag {
        flag: "--wavelength-nm",
        bad: POSITIVE,
    },
    Flag {
        flag: "--relay-focal-mm",
        bad: POSITIVE,
    },
    Flag {
        flag: "--objective-focal-mm",
        bad: POSITIVE,
    },
    Flag {
        flag: "--c0-m2",
        bad: POSITIVE,
    },
    Flag {
        flag: "--stop-radius-mm",
        bad: POSITIVE,
    },
    Flag {
        flag: "--plate-aperture-radius-mm",
        bad: POSITIVE,
    },
    Flag {
        flag: "--pixel-pitch-um",
        bad: POSITIVE,
    },
    Flag {
        flag: "--slm-pitch-um",
        bad: POSITIVE,
    },
];

/// A command, the arguments that make the rest of its command line valid, the inputs it needs,
/// and its float and whole-number flags with their bad values.
struct Command {
    name: &'static str,
    base: &'static [&'static str],
    setup: fn() -> Vec<Setup>,
    floats: Vec<Flag>,
    /// Whole-number flags: values clap accepts but the range refuses (exit 1); each also gets
    /// `NaN` and `-1`, which clap refuses (exit 2).
    counts: Vec<(&'static str, &'static [&'static str])>,
}

fn none() -> Vec<Setup> {
    Vec::new()
}

fn commands() -> Vec<Command> {
    let mut aperture_floats: Vec<Flag> = OPTICS.to_vec();
    aperture_floats.extend([
        Flag {
            flag: "--ramp-max",
            bad: &["NaN", "0", "0.6", "-1"],
        },
        Flag {
            flag: "--level",
            bad: SHARE,
        },
        Flag {
            flag: "--focus-offset-d",
            bad: NONFINITE,
        },
    ]);
    let mut psf_floats: Vec<Flag> = OPTICS
        .iter()
        .map(|f| Flag {
            flag: f.flag,
            bad: &["NaN", "1e300"],
        })
        .collect();
    psf_floats.extend([
        Flag {
            flag: "--ramp",
            bad: &["NaN", "0.6", "-inf"],
        },
        Flag {
            flag: "--focus-offset-d",
            bad: NONFINITE,
        },
        Flag {
            flag: "--object-d",
            bad: &["NaN", "inf", "-1e9"],
        },
        Flag {
            flag: "--focus-gain",
            bad: &["NaN", "inf"],
        },
        Flag {
            flag: "--plate-rotation-rad",
            bad: &["NaN", "10"],
        },
    ]);
    vec![
        Command {
            name: "aperture",
            base: &["aperture", "--plot", "{T}/aperture.png", "--force"],
            setup: || vec![super::write("aperture.png", "an earlier plot")],
            floats: aperture_floats,
            counts: vec![
                ("--steps", &["0", "1", "100000001"]),
                ("--mask-size", &["0", "100000"]),
            ],
        },
        Command {
            name: "psf",
            base: &["psf", "-o", "{T}/psf.png", "--force"],
            setup: || vec![super::write("psf.png", "an earlier psf")],
            floats: psf_floats,
            counts: vec![
                ("--pupil-n", &["0", "4", "100000"]),
                ("--fft-n", &["0", "100", "10000000"]),
                ("--crop", &["0", "100000"]),
            ],
        },
        Command {
            name: "lut",
            base: &["lut", "--out-dir", "{T}/lut", "--force"],
            setup: || vec![super::write("lut/dioptre_lut.csv", "an earlier table")],
            floats: vec![
                Flag {
                    flag: "--wavelength-m",
                    bad: &["NaN", "-5e-7", "0", "1"],
                },
                Flag {
                    flag: "--throughput-floor",
                    bad: SHARE,
                },
                Flag {
                    flag: "--max-ramp-cpx",
                    bad: &["NaN", "0", "0.6"],
                },
                Flag {
                    flag: "--two-pi-grey",
                    bad: &["NaN", "0", "1", "300"],
                },
                Flag {
                    flag: "--focus-offset-d",
                    bad: NONFINITE,
                },
                Flag {
                    flag: "--response-wavelength-m",
                    bad: &["NaN", "-1"],
                },
            ],
            counts: vec![("--samples", &["0", "1", "1000000000"])],
        },
        Command {
            name: "pattern",
            base: &[
                "pattern",
                "--homography",
                "{T}/h.json",
                "--tilt-shift",
                "0,0,1,60,0,2,0,40,1",
                "--out",
                "{T}/pattern.png",
                "--force",
            ],
            setup: || {
                vec![
                    cases_data::homography("h.json"),
                    super::write("pattern.png", "an earlier pattern"),
                ]
            },
            floats: vec![
                Flag {
                    flag: "--map-scale-d",
                    bad: &["NaN", "inf", "0"],
                },
                Flag {
                    flag: "--map-offset-d",
                    bad: NONFINITE,
                },
                Flag {
                    flag: "--defocus-d",
                    bad: &["NaN", "inf"],
                },
                Flag {
                    flag: "--focus-offset-d",
                    bad: &["NaN", "-inf"],
                },
                Flag {
                    flag: "--throughput-floor",
                    bad: SHARE,
                },
            ],
            counts: vec![("--thin-radius-px", &["100000"])],
        },
        Command {
            name: "fit",
            base: &["fit", "{T}/stack", "--out", "{T}/out", "--force"],
            setup: || vec![super::copy("psf_stack", "stack")],
            floats: vec![Flag {
                flag: "--max-chi2-dof",
                bad: &["NaN", "0.5", "inf"],
            }],
            counts: vec![
                ("--pupil-n", &["0", "4", "100000"]),
                ("--crop", &["0", "100000"]),
                ("--fft-factor", &["0", "1", "17"]),
                ("--max-iters", &["0"]),
                ("--max-evals", &["0"]),
                ("--holdout-folds", &["100000"]),
                ("--grid-pupil-n", &["0", "100000"]),
                ("--grid-crop", &["0"]),
                ("--grid-fft-factor", &["0", "1"]),
            ],
        },
        Command {
            name: "fit-study",
            base: &[
                "fit-study",
                "--truth",
                "{T}/truth.toml",
                "--csv",
                "{T}/study.csv",
                "--zernike",
                "5-8",
            ],
            setup: || vec![super::copy("psf_stack_truth.toml", "truth.toml")],
            floats: vec![],
            counts: vec![
                ("--seeds", &["0"]),
                ("--pupil-n", &["100000"]),
                ("--fft-factor", &["0"]),
                ("--crop", &["0"]),
            ],
        },
        Command {
            name: "cdaf",
            base: &[
                "autofocus",
                "cdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
            ],
            setup: || vec![super::copy("replay_step_edge", "replay")],
            floats: vec![Flag {
                flag: "--focus-offset-d",
                bad: NONFINITE,
            }],
            counts: vec![("--iterations", &["0", "100000"]), ("--segments", &["0"])],
        },
        Command {
            name: "pdaf",
            base: &[
                "autofocus",
                "pdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
            ],
            setup: || vec![super::copy("replay_dual_pixel", "replay")],
            floats: vec![
                Flag {
                    flag: "--focus-offset-d",
                    bad: NONFINITE,
                },
                Flag {
                    flag: "--start-focus-d",
                    bad: &["NaN", "inf"],
                },
                Flag {
                    flag: "--tolerance-d",
                    bad: &["NaN", "0", "-1"],
                },
                Flag {
                    flag: "--approach-d-per-frame",
                    bad: &["NaN", "1e9"],
                },
                Flag {
                    flag: "--motion-prediction-gain",
                    bad: &["NaN", "inf"],
                },
            ],
            counts: vec![
                ("--frames", &["1000000000"]),
                ("--max-captures", &["0"]),
                ("--segments", &["0"]),
                ("--latency-frames", &["100000"]),
            ],
        },
        Command {
            name: "register",
            base: &[
                "register",
                "--pattern",
                "{M}/slm_checkerboard.png",
                "--capture",
                "{M}/capture_checkerboard_135deg.jpg",
                "--out",
                "{T}/h.json",
            ],
            setup: none,
            floats: vec![Flag {
                flag: "--threshold-px",
                bad: &["NaN", "0", "-1", "inf"],
            }],
            counts: vec![],
        },
        Command {
            name: "bench-slm",
            base: &["bench-slm"],
            setup: none,
            floats: vec![],
            counts: vec![("--runs", &["0"])],
        },
        Command {
            name: "bench",
            base: &["bench", "--filter", "none-such"],
            setup: none,
            floats: vec![],
            counts: vec![("--repeats", &["0"])],
        },
    ]
}

fn flag_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for c in commands() {
        let mut push = |flag: &str, value: &str, code: i32| {
            let arg = format!("{flag}={value}");
            let mut args: Vec<&str> = c.base.to_vec();
            args.push(&arg);
            let mut case = Case::new(format!("{} {arg}", c.name), &args, code, flag);
            for s in (c.setup)() {
                case = case.with(s);
            }
            out.push(case);
        };
        for f in &c.floats {
            for v in f.bad {
                push(f.flag, v, 1);
            }
        }
        for (flag, bad) in &c.counts {
            for v in *bad {
                push(flag, v, 1);
            }
            for v in ["NaN", "-1"] {
                push(flag, v, 2);
            }
        }
    }
    out
}
