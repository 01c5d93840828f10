//! Tuning the ECU parameters against the battery (`hitchbench tune`).
//!
//! The optimiser is argmin's Nelder-Mead (derivative-free: each evaluation is a battery run).
//! It works in normalised coordinates `u in [0, 1]^n` (`u = 0` the lower bound of a parameter,
//! `1` the upper): a point outside the box is clamped into it for the runs and pays a penalty
//! `1000 * |u - clamp(u)|^2`, so the simplex comes back inside. The first vertex is the preset
//! (clamped into the bounds); the other `n` vertices step from it along each axis by a length
//! drawn from `[0.15, 0.35]` with a seeded generator (towards the inside of the box), so a seed
//! fixes the whole search: the runs are deterministic lockstep runs.
//!
//! The objective of an evaluation is the sum of the training fields' costs plus
//! `violation_penalty` per hard violation. Every evaluation counts against `budget` (the
//! initial simplex too); the best evaluation seen is the result. When Nelder-Mead converges
//! (simplex spread below 1e-9) before the budget is spent, it restarts from the best point
//! with a fresh seeded simplex; a point evaluated before is taken from a memo, not run again. A held-out field, not used in
//! the search, is scored at the end with the preset and with the result.

use crate::battery::{Battery, BatteryError, Job, JobOptions, JobResult, run_jobs};
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use hitchbench_ecu::{EcuConfig, EcuParams};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::sync::atomic::Ordering;

/// A parameter and its search bounds: `NAME=LO..HI`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParamBound {
    /// ECU parameter name ([`EcuParams::tunable`]).
    pub name: &'static str,
    /// Lower bound.
    pub lo: f64,
    /// Upper bound.
    pub hi: f64,
}

fn valid_names() -> String {
    EcuParams::tunable()
        .iter()
        .map(|s| format!("{} ({} ..= {} {})", s.name, s.min, s.max, s.unit))
        .collect::<Vec<_>>()
        .join(", ")
}

impl ParamBound {
    /// Parses `NAME=LO..HI`; the name must be tunable and `min <= LO < HI <= max` of its
    /// range.
    pub fn parse(s: &str) -> Result<ParamBound, BatteryError> {
        let (name, range) = s.split_once('=').ok_or_else(|| {
            BatteryError::Params(format!(
                "`{s}`: expected NAME=LO..HI (e.g. draft_gain_per_ref=0.1..2)"
            ))
        })?;
        let name = name.trim();
        let spec = EcuParams::tunable()
            .iter()
            .find(|p| p.name == name)
            .ok_or_else(|| {
                BatteryError::Params(format!(
                    "`{name}` is not a tunable ECU parameter; valid names: {}",
                    valid_names()
                ))
            })?;
        let (lo, hi) = range.split_once("..").ok_or_else(|| {
            BatteryError::Params(format!(
                "`{s}`: expected NAME=LO..HI (e.g. {name}={}..{})",
                spec.min, spec.max
            ))
        })?;
        let num = |t: &str| {
            t.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    BatteryError::Params(format!("`{s}`: `{}` is not a number", t.trim()))
                })
        };
        let (lo, hi) = (num(lo)?, num(hi)?);
        if lo >= hi {
            return Err(BatteryError::Params(format!(
                "`{s}`: the lower bound must be below the upper"
            )));
        }
        if lo < spec.min || hi > spec.max {
            return Err(BatteryError::Params(format!(
                "`{s}`: bounds outside the range of {name}: {} ..= {} {}",
                spec.min, spec.max, spec.unit
            )));
        }
        Ok(ParamBound {
            name: spec.name,
            lo,
            hi,
        })
    }

    /// Parses a comma-separated list (each name once).
    pub fn parse_list(s: &str) -> Result<Vec<ParamBound>, BatteryError> {
        let mut v: Vec<ParamBound> = Vec::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let b = Self::parse(part)?;
            if v.iter().any(|x| x.name == b.name) {
                return Err(BatteryError::Params(format!("`{}` given twice", b.name)));
            }
            v.push(b);
        }
        if v.is_empty() {
            return Err(BatteryError::Params(format!(
                "no parameters to tune; give NAME=LO..HI,...; valid names: {}",
                valid_names()
            )));
        }
        Ok(v)
    }
}

/// How to tune.
#[derive(Clone)]
pub struct TuneOptions {
    /// What to tune.
    pub params: Vec<ParamBound>,
    /// Battery evaluations allowed (the initial simplex included).
    pub budget: usize,
    /// Seed of the initial simplex.
    pub seed: u64,
    /// A field left out of the search and scored at the end.
    pub holdout: Option<String>,
    /// Threads, stop flag (recordings are not made while tuning).
    pub jobs: JobOptions,
}

/// One evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// 1-based number.
    pub evaluation: usize,
    /// The parameters run (clamped into the bounds).
    pub params: BTreeMap<String, f64>,
    /// Sum of the training fields' costs.
    pub cost: f64,
    /// Hard violations over the training fields.
    pub violations: usize,
    /// What the optimiser minimises: cost + penalty per violation (+ the box penalty).
    pub objective: f64,
    /// The best objective so far.
    pub best_objective: f64,
}

/// The held-out field's scores with the preset and with the tuned parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Holdout {
    /// The field.
    pub field: String,
    /// With the preset.
    pub preset: JobResult,
    /// With the tuned parameters.
    pub tuned: JobResult,
}

/// The outcome.
#[derive(Debug, Clone, Serialize)]
pub struct TuneOutcome {
    /// The parameters and bounds.
    pub params: Vec<ParamBound>,
    /// Training fields.
    pub fields: Vec<String>,
    /// Seed.
    pub seed: u64,
    /// Budget.
    pub budget: usize,
    /// Why the search ended (`budget (R restarts)`, `converged after R restarts`, `stopped
    /// by signal`).
    pub ended: String,
    /// The preset's evaluation (the first).
    pub preset: Evaluation,
    /// The best evaluation.
    pub best: Evaluation,
    /// Every evaluation in order.
    pub history: Vec<Evaluation>,
    /// The held-out field, if one was given.
    pub holdout: Option<Holdout>,
    /// The tuned preset (the battery's preset with the best parameters).
    #[serde(skip)]
    pub tuned: EcuConfig,
}

struct Search<'a> {
    battery: &'a Battery,
    train: Vec<usize>,
    opts: &'a TuneOptions,
    progress: &'a (dyn Fn(&Evaluation) + Sync),
    state: Mutex<SearchState>,
}

#[derive(Default)]
struct SearchState {
    history: Vec<Evaluation>,
    /// Normalised point (bits) -> objective: a point seen before is not run again.
    memo: HashMap<Vec<u64>, f64>,
    /// Normalised point of each history entry.
    points: Vec<Vec<f64>>,
    failure: Option<BatteryError>,
    /// Why the search stops (budget, signal, failure): once set, every cost is answered with
    /// `+inf` without a run, so Nelder-Mead (whose `init` unwraps the cost) never sees an
    /// error and the executor ends at its iteration limit.
    halted: Option<&'static str>,
}

/// The simplex around `x`: `x`, then one seeded step of 0.15-0.35 per axis (towards the
/// inside of the unit box).
fn simplex(x: &[f64], rng: &mut StdRng) -> Vec<Vec<f64>> {
    let mut s = vec![x.to_vec()];
    for i in 0..x.len() {
        let mut v = x.to_vec();
        let step: f64 = rng.random_range(0.15..0.35);
        if let Some(c) = v.get_mut(i) {
            *c = if *c + step <= 1.0 {
                *c + step
            } else {
                *c - step
            };
        }
        s.push(v);
    }
    s
}

const BUDGET_SPENT: &str = "evaluation budget spent";
const STOPPED: &str = "stopped by signal";
const FAILED: &str = "a battery run failed";

impl Search<'_> {
    fn evaluations(&self) -> usize {
        self.state.lock().map_or(0, |s| s.history.len())
    }

    /// The normalised point of the best evaluation so far.
    fn best_u(&self) -> Option<Vec<f64>> {
        let st = self.state.lock().ok()?;
        let (k, _) = st
            .history
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.objective.total_cmp(&b.1.objective))?;
        st.points.get(k).cloned()
    }

    fn point(&self, u: &[f64]) -> (BTreeMap<String, f64>, f64) {
        let mut m = BTreeMap::new();
        let mut box_penalty = 0.0;
        for (b, &x) in self.opts.params.iter().zip(u) {
            let c = if x.is_finite() {
                x.clamp(0.0, 1.0)
            } else {
                0.5
            };
            box_penalty += if x.is_finite() { (x - c).powi(2) } else { 1.0 };
            m.insert(b.name.to_string(), b.lo + c * (b.hi - b.lo));
        }
        (m, 1000.0 * box_penalty)
    }

    /// Runs the training fields at `u`; `None` when a signal stopped the runs (a partial
    /// evaluation is not kept).
    fn evaluate(&self, u: &[f64]) -> Result<Option<f64>, BatteryError> {
        let (params, box_penalty) = self.point(u);
        let jobs: Vec<Job> = self
            .train
            .iter()
            .enumerate()
            .map(|(k, &f)| Job {
                index: k,
                field: f,
                point: 0,
            })
            .collect();
        let results = run_jobs(self.battery, &jobs, &|_| params.clone(), &self.opts.jobs)?;
        if self.opts.jobs.stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        let cost: f64 = results.iter().map(|r| r.cost).sum();
        let violations: usize = results.iter().map(|r| r.violations.len()).sum();
        let objective = cost + self.battery.violation_penalty * violations as f64 + box_penalty;
        let mut st = self
            .state
            .lock()
            .map_err(|_| BatteryError::Params("tuning state poisoned".into()))?;
        let best = st
            .history
            .last()
            .map_or(objective, |e| e.best_objective.min(objective));
        let e = Evaluation {
            evaluation: st.history.len() + 1,
            params,
            cost,
            violations,
            objective,
            best_objective: best,
        };
        (self.progress)(&e);
        st.history.push(e);
        st.points.push(u.to_vec());
        st.memo
            .insert(u.iter().map(|x| x.to_bits()).collect(), objective);
        Ok(Some(objective))
    }
}

/// The cost function argmin owns: a reference to the search, which outlives the executor.
struct Cost<'s, 'a>(&'s Search<'a>);

impl CostFunction for Cost<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, u: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.0.cost_or_halt(u))
    }
}

impl Search<'_> {
    fn halt(&self, why: &'static str) -> f64 {
        if let Ok(mut st) = self.state.lock() {
            st.halted.get_or_insert(why);
        }
        f64::INFINITY
    }

    fn halted(&self) -> Option<&'static str> {
        self.state.lock().map_or(Some(FAILED), |s| s.halted)
    }

    /// The objective at `u` (from the memo, or a battery run), or `+inf` once the search is
    /// halted (budget spent, signal, a failed run): never an error (see `SearchState::halted`).
    fn cost_or_halt(&self, u: &[f64]) -> f64 {
        if self.halted().is_some() {
            return f64::INFINITY;
        }
        let key: Vec<u64> = u.iter().map(|x| x.to_bits()).collect();
        if let Some(v) = self
            .state
            .lock()
            .ok()
            .and_then(|s| s.memo.get(&key).copied())
        {
            return v;
        }
        if self.evaluations() >= self.opts.budget {
            return self.halt(BUDGET_SPENT);
        }
        if self.opts.jobs.stop.load(Ordering::Relaxed) {
            return self.halt(STOPPED);
        }
        match self.evaluate(u) {
            Ok(Some(v)) => v,
            Ok(None) => self.halt(STOPPED),
            Err(e) => {
                if let Ok(mut st) = self.state.lock() {
                    st.failure = Some(e);
                }
                self.halt(FAILED)
            }
        }
    }
}

pub fn tune(
    battery: &Battery,
    opts: &TuneOptions,
    progress: &(dyn Fn(&Evaluation) + Sync),
) -> Result<TuneOutcome, BatteryError> {
    let n = opts.params.len();
    if opts.budget < n + 1 {
        return Err(BatteryError::Params(format!(
            "--budget {}: at least {} evaluations are needed (the initial simplex of {n} parameters)",
            opts.budget,
            n + 1
        )));
    }
    let holdout = opts
        .holdout
        .as_deref()
        .map(|h| battery.field_index(h))
        .transpose()?;
    let train: Vec<usize> = (0..battery.fields.len())
        .filter(|i| Some(*i) != holdout)
        .collect();
    if train.is_empty() {
        return Err(BatteryError::Params(
            "no field left to tune on once the holdout is taken out".into(),
        ));
    }
    // The initial simplex: the preset, then one step per axis.
    let x0: Vec<f64> = opts
        .params
        .iter()
        .map(|b| {
            let v = battery.ecu.params.get_by_name(b.name).unwrap_or(b.lo);
            ((v - b.lo) / (b.hi - b.lo)).clamp(0.0, 1.0)
        })
        .collect();
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let search = Search {
        battery,
        train: train.clone(),
        opts,
        progress,
        state: Mutex::new(SearchState::default()),
    };
    // Nelder-Mead from the preset; when it converges before the budget is spent, it restarts
    // from the best point with a fresh seeded simplex (points seen before come from the memo,
    // not from new runs), until the budget is spent or a restart finds nothing new.
    let mut start = x0;
    let mut restarts = 0usize;
    let ended = loop {
        let before = search.evaluations();
        let solver = NelderMead::new(simplex(&start, &mut rng))
            .with_sd_tolerance(1e-9)
            .map_err(|e| BatteryError::Params(format!("Nelder-Mead: {e}")))?;
        let run = Executor::new(Cost(&search), solver)
            .configure(|s| s.max_iters(opts.budget as u64))
            .run();
        if let Some(why) = search.halted() {
            if why == FAILED {
                let failure = search.state.lock().ok().and_then(|mut s| s.failure.take());
                return Err(failure.unwrap_or_else(|| {
                    BatteryError::Params("tuning failed: a battery run failed".into())
                }));
            }
            if why == STOPPED {
                break STOPPED.to_string();
            }
            break format!("budget ({restarts} restarts)");
        }
        match &run {
            Ok(_) => {
                if search.evaluations() == before || restarts >= opts.budget {
                    break format!("converged after {restarts} restarts");
                }
                restarts += 1;
                start = search.best_u().unwrap_or(start);
            }
            Err(e) => return Err(BatteryError::Params(format!("Nelder-Mead: {e}"))),
        }
    };
    let history = search
        .state
        .into_inner()
        .map_err(|_| BatteryError::Params("tuning state poisoned".into()))?
        .history;
    let (Some(preset), Some(best)) = (
        history.first().cloned(),
        history
            .iter()
            .min_by(|a, b| a.objective.total_cmp(&b.objective))
            .cloned(),
    ) else {
        return Err(BatteryError::Params(
            "stopped before the first evaluation".into(),
        ));
    };
    let mut tuned = battery.ecu;
    for (k, v) in &best.params {
        tuned
            .params
            .set_by_name(k, *v)
            .map_err(|e| BatteryError::Params(format!("{k} = {v}: {e}")))?;
    }
    let stopped = ended == STOPPED;
    let holdout = match holdout {
        Some(h) if !stopped => {
            let jobs = [
                Job {
                    index: 0,
                    field: h,
                    point: 0,
                },
                Job {
                    index: 1,
                    field: h,
                    point: 1,
                },
            ];
            let points = [preset.params.clone(), best.params.clone()];
            let mut r = run_jobs(
                battery,
                &jobs,
                &|p| points.get(p).cloned().unwrap_or_default(),
                &opts.jobs,
            )?;
            let tuned_r = r.pop();
            let preset_r = r.pop();
            match (preset_r, tuned_r) {
                (Some(preset), Some(tuned)) => Some(Holdout {
                    field: preset.field.clone(),
                    preset,
                    tuned,
                }),
                _ => None,
            }
        }
        _ => None,
    };
    Ok(TuneOutcome {
        params: opts.params.clone(),
        fields: train
            .iter()
            .filter_map(|&i| battery.fields.get(i).map(|f| f.name.clone()))
            .collect(),
        seed: opts.seed,
        budget: opts.budget,
        ended,
        preset,
        best,
        history,
        holdout,
        tuned,
    })
}
