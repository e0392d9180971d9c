//! The cases of the bounded-stopping tests, shared by the in-process abort test
//! (tests/e2e/abort.rs) and the SIGTERM test of the binary (daemon/kovacsd/tests/signals.rs):
//! for every step that drives the rig, of every protocol kind, a protocol on the small MD
//! scene whose clip in that step lasts a minute of rig time (tens of seconds of compute).

pub const MD_SMOKE: &str = include_str!("../../protocols/md-smoke.toml");
pub const MD_SMALL: &str = include_str!("../../sim-backend/scenes/md-small.toml");

/// A family of two curves on the small MD scene, with md-smoke's steady criteria.
pub fn md_family(kind: &str) -> String {
    let extra = if kind == "step-down" {
        "[collapse]\nskip = 0.02\nfloor = 0.05\nnoise_z = 3.0\n"
    } else {
        "[transient]\nskip = 0.02\nbins = 10\n"
    };
    format!(
        "kind = \"{kind}\"\nname = \"md-family\"\nfrequency = 643.217\ngamma_0 = [12.5, 10.5]\n\
         gamma_s = 5.0\nrealizations = 2\ncamera_fps = 1000.0\nseed = 4\n\n\
         [steady]\nwindow = 0.1\nrel_tol = 0.05\nz = 3.0\nconsecutive = 2\nmax_wait = 10.0\n\
         average = 0.2\nlevel_cycles = 64\nlevel_tolerance = 0.05\n\n\
         [relaxation]\npre = 0.02\nrecord = 0.5\n\n{extra}"
    )
}

/// One case: a protocol whose clip in `step` lasts a minute.
pub struct Case {
    pub name: &'static str,
    pub protocol: String,
    /// The step whose long clip the abort lands in (what the in-process test watches)...
    #[allow(dead_code)]
    pub step: &'static str,
    /// ...and what `kovacsd run` logs when the step starts (what the SIGTERM test watches).
    #[allow(dead_code)]
    pub log_line: &'static str,
}

pub fn cases() -> Vec<Case> {
    let kovacs = |step, log_line, from: &str, to: &str| Case {
        name: step,
        protocol: MD_SMOKE.replace(from, to),
        step,
        log_line,
    };
    let mut cases = vec![
        kovacs("1-steady", "step 1/5", "average = 0.2", "average = 60.0"),
        // Step 2's steady state is averaged as long as step 1's: long enough that the step
        // outlasts the tests' second of waiting into it with seconds to spare (40 s of rig
        // time: about 3 s of compute on 2 cores, where 12 s left 0.1 s and lost the race
        // under load), short enough that step 1 passes in a few seconds.
        kovacs(
            "2-steady-gamma_w",
            "step 2/5",
            "average = 0.2",
            "average = 40.0",
        ),
        kovacs("3-relaxation", "step 3/5", "record = 1.0", "record = 60.0"),
        kovacs("5-kovacs", "step 5/5", "record = 0.3", "record = 60.0"),
    ];
    // Both family kinds start their steady state at Gamma_s and their first curve together.
    for (kind, names) in [
        (
            "step-down",
            ["step-down 1-steady", "step-down 3-relaxation"],
        ),
        ("manifold", ["manifold 1-steady", "manifold 3-relaxation"]),
    ] {
        let family = md_family(kind);
        for (name, step, from, to) in [
            (names[0], "1-steady", "average = 0.2", "average = 60.0"),
            (names[1], "3-relaxation", "record = 0.5", "record = 60.0"),
        ] {
            cases.push(Case {
                name,
                protocol: family.replace(from, to),
                step,
                log_line: "curves of 2 realizations",
            });
        }
    }
    cases
}
