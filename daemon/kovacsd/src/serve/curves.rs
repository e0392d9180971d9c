//! `GET /api/runs/{id}/curves` and `/table`: the curves and the Kovacs table of a run, from
//! its live progress while it runs (and until the next run starts), else from its
//! `results.json`. Every curve is decimated here, not in the browser.

use super::decimate::{min_max_indices, pick};
use kovacs_run::analysis::AveragedCurve;
use kovacs_run::progress::{KovacsRow, Progress};
use serde::Serialize;
use serde_json::Value;

/// Points per curve when the request names none, and the bounds a request is clamped to.
pub const DEFAULT_POINTS: usize = 1000;
pub const MIN_POINTS: usize = 10;
pub const MAX_POINTS: usize = 20_000;

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Curves {
    /// The realization in progress: T per frame against rig seconds from its trigger.
    pub live: LiveCurve,
    pub relaxation: Option<Relaxation>,
    pub waiting_times: Vec<WaitingTime>,
    pub kovacs: Vec<KovacsCurve>,
    /// (t, Gamma) of the levels commanded on the realization in progress, on `live`'s axis.
    pub setpoint: Vec<[f64; 2]>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LiveCurve {
    pub t: Vec<f64>,
    #[serde(rename = "T")]
    pub temperature: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Relaxation {
    pub t: Vec<f64>,
    #[serde(rename = "T")]
    pub temperature: Vec<f64>,
    pub stderr: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WaitingTime {
    pub gamma_w: f64,
    pub t_w: f64,
    pub t_s_star: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KovacsCurve {
    pub gamma_w: f64,
    pub t: Vec<f64>,
    #[serde(rename = "H")]
    pub h: Vec<f64>,
    pub stderr: Vec<f64>,
}

/// The points a request asks for, clamped.
pub fn clamp_points(points: Option<usize>) -> usize {
    points
        .unwrap_or(DEFAULT_POINTS)
        .clamp(MIN_POINTS, MAX_POINTS)
}

fn decimated(
    t: &[f64],
    y: &[f64],
    stderr: &[f64],
    points: usize,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = t.len().min(y.len());
    let keep = min_max_indices(&y[..n], points);
    let err = if stderr.len() >= n {
        pick(stderr, &keep)
    } else {
        Vec::new()
    };
    (pick(t, &keep), pick(y, &keep), err)
}

/// From a run's live progress.
pub fn from_progress(progress: &Progress, points: usize) -> Curves {
    progress.with_data(|d| {
        let zero = d.live.trigger.unwrap_or(0.0);
        let keep = min_max_indices(&d.live.temperature, points);
        let live = LiveCurve {
            t: keep.iter().map(|&i| d.live.at[i] - zero).collect(),
            temperature: pick(&d.live.temperature, &keep),
        };
        let relaxation = d.relaxation.as_ref().map(|c: &AveragedCurve| {
            let (t, temperature, stderr) = decimated(&c.t, &c.mean, &c.stderr, points);
            Relaxation {
                t,
                temperature,
                stderr,
            }
        });
        let kovacs = d
            .kovacs
            .values()
            .map(|(gamma_w, c)| {
                let (t, h, stderr) = decimated(&c.t, &c.mean, &c.stderr, points);
                KovacsCurve {
                    gamma_w: *gamma_w,
                    t,
                    h,
                    stderr,
                }
            })
            .collect();
        Curves {
            live,
            relaxation,
            waiting_times: d
                .waiting_times
                .iter()
                .map(|w| WaitingTime {
                    gamma_w: w.gamma_w,
                    t_w: w.t_w,
                    t_s_star: w.t_s_star,
                })
                .collect(),
            kovacs,
            setpoint: d
                .live
                .setpoint
                .iter()
                .map(|&(at, g)| [at - zero, g])
                .collect(),
        }
    })
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .map(|a| a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect())
        .unwrap_or_default()
}

fn float(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// From a `results.json` (a finished run).
pub fn from_results(results: &Value, points: usize) -> Curves {
    let curves = &results["curves"];
    let relaxation = curves["relaxation"].get("T").map(|c| {
        let (t, temperature, stderr) = decimated(
            &floats(&c["t"]),
            &floats(&c["mean"]),
            &floats(&c["stderr"]),
            points,
        );
        Relaxation {
            t,
            temperature,
            stderr,
        }
    });
    let kovacs = curves["kovacs"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|k| {
                    let h = k["curves"].get("H")?;
                    let (t, h, stderr) = decimated(
                        &floats(&h["t"]),
                        &floats(&h["mean"]),
                        &floats(&h["stderr"]),
                        points,
                    );
                    Some(KovacsCurve {
                        gamma_w: float(&k["gamma_w"]),
                        t,
                        h,
                        stderr,
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    let waiting_times = results["waiting_times"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|w| WaitingTime {
                    gamma_w: float(&w["gamma_w"]),
                    t_w: float(&w["t_w"]),
                    t_s_star: float(&w["T_s_star"]),
                })
                .collect()
        })
        .unwrap_or_default();
    Curves {
        live: LiveCurve::default(),
        relaxation,
        waiting_times,
        kovacs,
        setpoint: Vec::new(),
    }
}

/// The table so far from a run's progress.
pub fn table_from_progress(progress: &Progress) -> Vec<KovacsRow> {
    progress.with_data(|d| d.rows.values().cloned().collect())
}

/// The table of a `results.json`.
pub fn table_from_results(results: &Value) -> Vec<KovacsRow> {
    results["kovacs"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|k| KovacsRow {
                    gamma_w: float(&k["gamma_w"]),
                    t_w: float(&k["t_w"]),
                    h_min: float(&k["H_min"]),
                    h_min_err: float(&k["H_min_err"]),
                    t_min: float(&k["t_min"]),
                    t_m: k["t_m"].as_f64(),
                    t_s_star: float(&k["T_s_star"]),
                    switch_mismatch: float(&k["switch_mismatch"]),
                    realizations: k["realizations"].as_u64().unwrap_or(0) as u32,
                })
                .collect()
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_are_clamped() {
        assert_eq!(clamp_points(None), DEFAULT_POINTS);
        assert_eq!(clamp_points(Some(1)), MIN_POINTS);
        assert_eq!(clamp_points(Some(1 << 30)), MAX_POINTS);
    }

    #[test]
    fn results_json_curves_are_read_and_decimated() {
        let n = 5000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let h: Vec<f64> = t.iter().map(|t| -0.01 * t * (-t).exp()).collect();
        let results = serde_json::json!({
            "waiting_times": [{"gamma_w": 8.5, "t_w": 0.1, "T_s_star": 2e-6}],
            "kovacs": [{"gamma_w": 8.5, "t_w": 0.1, "H_min": -0.0037, "H_min_err": 1e-4,
                        "t_min": 1.0, "t_m": null, "T_s_star": 2e-6, "switch_mismatch": 1e-4,
                        "realizations": 3}],
            "curves": {
                "relaxation": {"T": {"t": t, "mean": h, "stderr": vec![0.0; n], "count": vec![1; n]}},
                "kovacs": [{"gamma_w": 8.5, "curves": {"H": {"t": t, "mean": h, "stderr": vec![0.0; n]}}}]
            }
        });
        let c = from_results(&results, 100);
        let k = &c.kovacs[0];
        assert!(k.t.len() <= 100 && k.t.len() == k.h.len() && k.h.len() == k.stderr.len());
        // The minimum of -0.01 t e^-t is at t = 1: the decimated curve keeps it.
        let (i, min) =
            k.h.iter().enumerate().fold(
                (0, f64::INFINITY),
                |a, (i, &v)| if v < a.1 { (i, v) } else { a },
            );
        assert!((k.t[i] - 1.0).abs() < 2e-3, "{}", k.t[i]);
        assert!((min + 0.01 / std::f64::consts::E).abs() < 1e-9);
        assert_eq!(c.waiting_times[0].t_s_star, 2e-6);
        let table = table_from_results(&results);
        assert_eq!(table[0].h_min, -0.0037);
        assert_eq!(table[0].t_m, None);
    }
}
