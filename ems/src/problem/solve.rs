//! Solving: clarabel stages, block rounding, slack on failure, warm re-solves.

use super::assemble::*;
use super::*;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use std::time::Instant;
// ---------------------------------------------------------------------------------------
// Solving
// ---------------------------------------------------------------------------------------

/// The raw outcome of one clarabel solve.
pub(super) enum Outcome {
    /// A solution (`almost` = reduced accuracy).
    Solved {
        x: Vec<f64>,
        z: Vec<f64>,
        almost: bool,
    },
    /// Primal infeasible (certificate found, possibly at reduced accuracy).
    Infeasible,
    /// No usable answer: iteration/time limit, numerical trouble, lack of progress.
    Failed(SolverStatus),
}

#[derive(Default)]
pub(super) struct Stats {
    pub(super) statuses: Vec<(String, String)>,
    pub(super) iterations: u32,
    pub(super) solve_time_s: f64,
    pub(super) solves: usize,
    pub(super) size: (usize, usize),
}

#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    pr: &DispatchProblem,
    fixed: &[Vec<Option<f64>>],
    slack: bool,
    caps: Option<&[f64]>,
    opts: &SolveOptions,
    stage: &str,
    stats: &mut Stats,
) -> Result<(Built, Outcome), ProblemError> {
    let built = build(pr, fixed, slack, caps);
    let mut refine = opts.iterative_refinement;
    loop {
        let outcome = run_clarabel(&built, opts, refine, stage, stats)?;
        // Without refinement first (faster here, same optimum); anything short of
        // `Solved` is retried once with clarabel's iterative refinement.
        let retry = !refine
            && matches!(
                outcome,
                Outcome::Solved { almost: true, .. } | Outcome::Failed(_)
            );
        if !retry {
            return Ok((built, outcome));
        }
        refine = true;
    }
}

/// clarabel's settings for `opts` (limits, tolerances, log), with or without iterative
/// refinement.
fn settings_for(opts: &SolveOptions, refine: bool) -> DefaultSettings<f64> {
    DefaultSettings::<f64> {
        verbose: opts.verbose,
        max_iter: opts.max_iter,
        time_limit: opts.time_limit_s,
        tol_feas: opts.tol,
        tol_gap_abs: opts.tol,
        tol_gap_rel: opts.tol,
        iterative_refinement_enable: refine,
        ..DefaultSettings::default()
    }
}

/// A clarabel solver of a built problem.
fn solver_for(built: &Built, settings: DefaultSettings<f64>) -> Result<DefaultSolver<f64>, String> {
    DefaultSolver::new(
        &built.p,
        &built.q,
        &built.a,
        &built.b,
        &built.cones,
        settings,
    )
    .map_err(|e| e.to_string())
}

pub(super) fn run_clarabel(
    built: &Built,
    opts: &SolveOptions,
    refine: bool,
    stage: &str,
    stats: &mut Stats,
) -> Result<Outcome, ProblemError> {
    let settings = settings_for(opts, refine);
    let stage = if refine && !opts.iterative_refinement {
        format!("{stage}+refinement")
    } else {
        stage.to_string()
    };
    let t0 = Instant::now();
    let mut solver = solver_for(built, settings).map_err(|e| ProblemError::Setup {
        stage: stage.clone(),
        message: e.to_string(),
    })?;
    solver.solve();
    let elapsed = t0.elapsed().as_secs_f64();
    let sol = &solver.solution;
    stats.iterations += sol.iterations;
    stats.solve_time_s += elapsed;
    stats.solves += 1;
    stats.size = (built.n, built.b.len());
    stats
        .statuses
        .push((stage.clone(), format!("{:?}", sol.status)));
    let outcome = match sol.status {
        SolverStatus::Solved => Outcome::Solved {
            x: sol.x.clone(),
            z: sol.z.clone(),
            almost: false,
        },
        SolverStatus::AlmostSolved => Outcome::Solved {
            x: sol.x.clone(),
            z: sol.z.clone(),
            almost: true,
        },
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            Outcome::Infeasible
        }
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
            return Err(ProblemError::Unbounded {
                stage,
                status: format!("{:?}", sol.status),
            })
        }
        SolverStatus::MaxIterations
        | SolverStatus::MaxTime
        | SolverStatus::NumericalError
        | SolverStatus::InsufficientProgress => Outcome::Failed(sol.status),
        SolverStatus::Unsolved | SolverStatus::CallbackTerminated => {
            return Err(ProblemError::Solver {
                stage,
                status: format!("{:?}", sol.status),
                iterations: sol.iterations,
            })
        }
    };
    Ok(outcome)
}

/// A relaxed solve ([`DispatchProblem::solve_relaxed`]): its plan, and what rounding it
/// needs.
pub struct Relaxed {
    stage: Stage,
    fixed: Vec<Vec<Option<f64>>>,
    stats: Stats,
    plan: Plan,
}

impl Relaxed {
    /// The relaxed plan (block groups unrounded).
    pub fn plan(&self) -> &Plan {
        &self.plan
    }
}

/// A solved stage: the build, its solution, and whether slack was on.
pub(super) struct Stage {
    pub(super) built: Built,
    pub(super) x: Vec<f64>,
    pub(super) z: Vec<f64>,
    pub(super) almost: bool,
    pub(super) slack: bool,
}

/// Solve with the given fixings: hard first (unless `slack` already), then with slack if
/// the hard problem is infeasible or fails. `Ok(None)`: hard infeasible and slack not
/// allowed here (`allow_slack = false`).
pub(super) fn solve_stage(
    pr: &DispatchProblem,
    fixed: &[Vec<Option<f64>>],
    slack: bool,
    allow_slack: bool,
    opts: &SolveOptions,
    stage: &str,
    stats: &mut Stats,
) -> Result<Option<Stage>, ProblemError> {
    if !slack {
        let (built, out) = run(pr, fixed, false, None, opts, stage, stats)?;
        match out {
            Outcome::Solved { x, z, almost } => {
                return Ok(Some(Stage {
                    built,
                    x,
                    z,
                    almost,
                    slack: false,
                }))
            }
            Outcome::Infeasible | Outcome::Failed(_) if !(allow_slack && opts.slack_on_failure) => {
                if let Outcome::Failed(st) = out {
                    return Err(ProblemError::Solver {
                        stage: stage.to_string(),
                        status: format!("{st:?}"),
                        iterations: stats.iterations,
                    });
                }
                return Ok(None);
            }
            Outcome::Infeasible | Outcome::Failed(_) => {}
        }
    }
    let stage_s = format!("{stage}+slack");
    let (built, out) = run(pr, fixed, true, None, opts, &stage_s, stats)?;
    let (x, z, almost) = match out {
        Outcome::Solved { x, z, almost } => (x, z, almost),
        Outcome::Infeasible => {
            return Err(ProblemError::Solver {
                stage: stage_s,
                status: "PrimalInfeasible (with slack: inconsistent fixings)".into(),
                iterations: stats.iterations,
            })
        }
        Outcome::Failed(st) => {
            return Err(ProblemError::Solver {
                stage: stage_s,
                status: format!("{st:?}"),
                iterations: stats.iterations,
            })
        }
    };
    // Second phase: slack capped at what the first phase needed (plus 1e-7 pu), original
    // objective only. Falls back to the first phase's plan if it does not solve.
    let caps: Vec<f64> = built
        .slack_vars
        .iter()
        .map(|&j| x[j].max(0.0) * (1.0 + 1e-8) + 1e-7)
        .collect();
    let stage_2 = format!("{stage}+slack capped");
    let (built2, out2) = run(pr, fixed, true, Some(&caps), opts, &stage_2, stats)?;
    if let Outcome::Solved {
        x: x2,
        z: z2,
        almost: almost2,
    } = out2
    {
        return Ok(Some(Stage {
            built: built2,
            x: x2,
            z: z2,
            almost: almost2,
            slack: true,
        }));
    }
    Ok(Some(Stage {
        built,
        x,
        z,
        almost,
        slack: true,
    }))
}

pub(super) fn shed_values(pr: &DispatchProblem, st: &Stage) -> Vec<Vec<f64>> {
    let t_n = pr.intervals();
    (0..pr.groups.len())
        .map(|g| {
            (0..t_n)
                .map(|t| match st.built.shed[g][t] {
                    Shed::Var(j) => st.x[j],
                    Shed::Fixed(v) => v,
                })
                .collect()
        })
        .collect()
}

impl DispatchProblem {
    /// The fixings the solve starts from: [`DispatchProblem::shed_fixed`], else free.
    fn initial_fixed(&self) -> Vec<Vec<Option<f64>>> {
        let t_n = self.intervals();
        (0..self.groups.len())
            .map(|g| match self.shed_fixed.get(g) {
                Some(row) if !row.is_empty() => row.clone(),
                _ => vec![None; t_n],
            })
            .collect()
    }

    /// Solve with default options.
    pub fn solve(&self) -> Result<Plan, ProblemError> {
        self.solve_with(&SolveOptions::default())
    }

    /// Solve: relaxed problem, block rounding, best-effort slack re-solve.
    ///
    /// clarabel statuses: `Solved` is optimal; `AlmostSolved` is accepted as
    /// [`PlanStatus::ReducedAccuracy`] (the checker's findings go to
    /// [`Plan::violations`]); `PrimalInfeasible` and `AlmostPrimalInfeasible` trigger the
    /// slack re-solve; `MaxIterations`, `MaxTime`, `NumericalError` and
    /// `InsufficientProgress` trigger the slack re-solve too (it is always feasible and
    /// better conditioned) and are errors if it fails the same way; `DualInfeasible` and
    /// `AlmostDualInfeasible` (unbounded, impossible with bounded variables) are
    /// [`ProblemError::Unbounded`]; `Unsolved` and `CallbackTerminated` are
    /// [`ProblemError::Solver`].
    pub fn solve_with(&self, opts: &SolveOptions) -> Result<Plan, ProblemError> {
        let relaxed = self.solve_relaxed(opts)?;
        self.round(relaxed, opts)
    }

    /// The relaxed solve alone (no block rounding), kept so that [`Self::round`] can
    /// round it later without solving it again; its plan is [`Relaxed::plan`].
    pub fn solve_relaxed(&self, opts: &SolveOptions) -> Result<Relaxed, ProblemError> {
        self.validate()?;
        let wall = Instant::now();
        let mut stats = Stats::default();
        let fixed = self.initial_fixed();
        let stage = solve_stage(self, &fixed, false, true, opts, "relaxed", &mut stats)?
            .expect("slack allowed");
        let plan = self.plan_from(&stage, &stats, wall);
        Ok(Relaxed {
            stage,
            fixed,
            stats,
            plan,
        })
    }

    /// Rounds a relaxed solve of this same problem (`opts.round_blocks`, as
    /// [`Self::solve_with`]); its statistics count from the relaxed solve on.
    pub fn round(&self, relaxed: Relaxed, opts: &SolveOptions) -> Result<Plan, ProblemError> {
        let Relaxed {
            stage,
            fixed,
            stats,
            plan: relaxed_plan,
        } = relaxed;
        let wall = Instant::now();
        let relaxed_wall_s = relaxed_plan.solver.wall_time_s;
        let mut plan = self.round_and_plan(stage, fixed, stats, wall, opts, Some(relaxed_plan))?;
        plan.solver.wall_time_s += relaxed_wall_s;
        Ok(plan)
    }

    /// One solve with every block group fixed at the level nearest its fraction in
    /// `relaxed_plan` (a relaxed plan of a problem like this one, e.g. the last pass of
    /// the plant coupling, whose linearisation this one updates): the rounding of
    /// [`Self::solve_with`] in one solve instead of two, where every block group has one
    /// priority (the levels' order cannot matter). Its [`Plan::rounding`] compares with
    /// `relaxed_plan`'s objective. `Ok(None)` when there are several priorities among
    /// the block groups, when `relaxed_plan` is not the problem's size, or when the
    /// rounded problem is infeasible (then [`Self::solve_with`] rounds up as it needs).
    pub fn solve_at_levels(
        &self,
        relaxed_plan: &Plan,
        opts: &SolveOptions,
    ) -> Result<Option<Plan>, ProblemError> {
        self.validate()?;
        let block_groups = self.block_groups();
        let t_n = self.intervals();
        let one_priority = block_groups
            .windows(2)
            .all(|w| self.groups[w[0]].priority == self.groups[w[1]].priority);
        let sized = relaxed_plan.shed_fraction.len() == self.groups.len()
            && relaxed_plan.shed_fraction.iter().all(|g| g.len() == t_n);
        if !opts.round_blocks || opts.round_first.is_some() || !one_priority || !sized {
            return Ok(None);
        }
        let wall = Instant::now();
        let mut stats = Stats::default();
        let mut fixed = self.initial_fixed();
        for &g in &block_groups {
            let levels = self.groups[g].shed.levels();
            for t in 0..t_n {
                if fixed[g][t].is_none() {
                    fixed[g][t] = Some(nearest_level(&levels, relaxed_plan.shed_fraction[g][t]));
                }
            }
        }
        let Some(stage) = solve_stage(self, &fixed, false, false, opts, "at levels", &mut stats)?
        else {
            return Ok(None);
        };
        let mut plan = self.plan_from(&stage, &stats, wall);
        plan.rounding = Some(rounding_of(self, relaxed_plan, &plan, Vec::new(), None));
        self.snap_levels(&mut plan, None);
        Ok(Some(plan))
    }

    /// The groups shed in blocks (a plan rounds them), by index.
    fn block_groups(&self) -> Vec<usize> {
        (0..self.groups.len())
            .filter(|&g| {
                !self.groups[g].critical && matches!(self.groups[g].shed, ShedMode::Blocks { .. })
            })
            .collect()
    }

    /// True when some group is shed in blocks (so that a plan is rounded).
    pub fn has_block_groups(&self) -> bool {
        !self.block_groups().is_empty()
    }

    /// Block rounding (module doc) from the relaxed `stage` solved with `fixed`, for
    /// every interval or the first `opts.round_first`; then the plan. `relaxed_plan`:
    /// the stage's plan when the caller has it already.
    fn round_and_plan(
        &self,
        mut stage: Stage,
        mut fixed: Vec<Vec<Option<f64>>>,
        mut stats: Stats,
        wall: Instant,
        opts: &SolveOptions,
        relaxed_plan: Option<Plan>,
    ) -> Result<Plan, ProblemError> {
        let t_n = self.intervals();
        let mut rounding = None;
        let block_groups = self.block_groups();
        if opts.round_blocks && !block_groups.is_empty() {
            let relaxed_plan = relaxed_plan.unwrap_or_else(|| self.plan_from(&stage, &stats, wall));
            // Priority levels, most valuable first; the block groups of one level are
            // rounded together and re-solved once.
            let mut levels_desc: Vec<f64> = block_groups
                .iter()
                .map(|&g| self.groups[g].priority)
                .collect();
            levels_desc.sort_by(|a, b| b.total_cmp(a));
            levels_desc.dedup();
            let mut rounded_up = Vec::new();
            let upto = t_n.min(opts.round_first.unwrap_or(t_n));
            for prio in levels_desc {
                let members: Vec<usize> = block_groups
                    .iter()
                    .copied()
                    .filter(|&g| self.groups[g].priority == prio)
                    .collect();
                let current = shed_values(self, &stage);
                let mut on_levels = true;
                for &g in &members {
                    let levels = self.groups[g].shed.levels();
                    for t in 0..upto {
                        let v = nearest_level(&levels, current[g][t]);
                        on_levels &= (v - current[g][t]).abs() < 1e-7;
                        fixed[g][t] = Some(v);
                    }
                }
                if on_levels {
                    continue;
                }
                let names: Vec<&str> = members
                    .iter()
                    .map(|&g| self.groups[g].name.as_str())
                    .collect();
                let name = format!("round {}", names.join(","));
                match solve_stage(self, &fixed, stage.slack, false, opts, &name, &mut stats)? {
                    Some(s) => stage = s,
                    None => {
                        for &g in &members {
                            let levels = self.groups[g].shed.levels();
                            for t in 0..upto {
                                fixed[g][t] = Some(ceil_level(&levels, current[g][t]));
                            }
                            rounded_up.push(self.groups[g].name.clone());
                        }
                        let name = format!("round up {}", names.join(","));
                        stage =
                            solve_stage(self, &fixed, stage.slack, true, opts, &name, &mut stats)?
                                .expect("slack allowed");
                    }
                }
            }
            rounding = Some((relaxed_plan, rounded_up));
        }
        let mut plan = self.plan_from(&stage, &stats, wall);
        if let Some((relaxed_plan, rounded_up)) = rounding {
            plan.rounding = Some(rounding_of(
                self,
                &relaxed_plan,
                &plan,
                rounded_up,
                opts.round_first,
            ));
        }
        if opts.round_blocks {
            self.snap_levels(&mut plan, opts.round_first);
        }
        Ok(plan)
    }

    /// Block groups on a level to 1e-7 (so not solved again) in the first `upto`
    /// intervals (all: `None`) take the level itself.
    fn snap_levels(&self, plan: &mut Plan, upto: Option<usize>) {
        for g in self.block_groups() {
            let levels = self.groups[g].shed.levels();
            for x in plan.shed_fraction[g]
                .iter_mut()
                .take(upto.unwrap_or(usize::MAX))
            {
                let v = nearest_level(&levels, *x);
                if (*x - v).abs() < 1e-7 {
                    *x = v;
                }
            }
        }
    }

    /// Turn a solved stage into a plan: polish, totals, objective, checker, binding.
    fn plan_from(&self, st: &Stage, stats: &Stats, wall: Instant) -> Plan {
        let t_n = self.intervals();
        let pb = self.bess.phase_rating_kva();
        let dt_h = self.dt_h();
        let b = &self.bess;
        let x = &st.x;
        let built = &st.built;
        // Decisions, clamped to their bounds (solver accuracy).
        let curtail_kw: Vec<f64> = (0..t_n)
            .map(|t| (x[built.c0 + t] * pb).clamp(0.0, self.pv_avail_kw[t]))
            .collect();
        let mut shed_fraction = shed_values(self, st);
        for (g, row) in shed_fraction.iter_mut().enumerate() {
            let hi = if self.groups[g].critical {
                0.0
            } else {
                self.groups[g].shed.max_fraction()
            };
            for v in row.iter_mut() {
                *v = v.clamp(0.0, hi);
            }
        }
        let vset_pu: Vec<f64> = built
            .vset0
            .map(|v0| (0..t_n).map(|t| x[v0 + t]).collect())
            .unwrap_or_default();
        // Derived quantities recomputed from the decisions (exact balances).
        let mut p_kw = vec![[0.0; 3]; t_n];
        let mut q_kvar = vec![[0.0; 3]; t_n];
        let mut shed_kw = vec![[0.0; 3]; t_n];
        for t in 0..t_n {
            for k in 0..3 {
                let (loss, q_feeder) =
                    self.loss_at_plan(t, k, &shed_fraction, curtail_kw[t], &vset_pu);
                let mut p = -(self.pv_avail_kw[t] - curtail_kw[t]) / 3.0 + loss;
                let mut q = q_feeder;
                for (g, grp) in self.groups.iter().enumerate() {
                    let f = shed_fraction[g][t];
                    p += (1.0 - f) * grp.p_kw[t][k];
                    q += (1.0 - f) * grp.q_kvar[t][k];
                    shed_kw[t][k] += f * grp.p_kw[t][k];
                }
                p_kw[t][k] = p;
                q_kvar[t][k] = q;
            }
        }
        let mut max_sim = 0.0f64;
        let mut charge_kw = vec![0.0; t_n];
        let mut discharge_kw = vec![0.0; t_n];
        for t in 0..t_n {
            let ch = x[built.ch0 + t] * pb;
            let dis = x[built.dis0 + t] * pb;
            max_sim = max_sim.max(ch.min(dis));
            let net: f64 = p_kw[t].iter().sum();
            charge_kw[t] = (-net).max(0.0);
            discharge_kw[t] = net.max(0.0);
        }
        let mut soc_kwh = Vec::with_capacity(t_n + 1);
        soc_kwh.push(b.e_kwh * b.soc_initial_pct / 100.0);
        for t in 0..t_n {
            let e = soc_kwh[t]
                + dt_h * (b.eta_charge * charge_kw[t] - discharge_kw[t] / b.eta_discharge);
            soc_kwh.push(e);
        }
        let soc_pct = soc_kwh.iter().map(|e| 100.0 * e / b.e_kwh).collect();
        let puf = p_kw
            .iter()
            .enumerate()
            .map(|(t, p)| puf_of(&self.puf_powers(t, p), pb))
            .collect();
        let mut plan = Plan {
            status: PlanStatus::Optimal,
            solver: SolverSummary {
                statuses: stats.statuses.clone(),
                iterations: stats.iterations,
                solve_time_s: stats.solve_time_s,
                wall_time_s: wall.elapsed().as_secs_f64(),
                solves: stats.solves,
                size: stats.size,
            },
            dt_s: self.dt_s,
            curtail_kw,
            shed_fraction,
            shed_kw,
            p_kw,
            q_kvar,
            charge_kw,
            discharge_kw,
            soc_kwh,
            soc_pct,
            puf,
            vset_pu,
            objective: ObjectiveTerms::default(),
            totals: Totals::default(),
            rounding: None,
            violations: Vec::new(),
            binding: Vec::new(),
            max_simultaneous_kw: max_sim,
            soc_value_per_kwh: soc_values(st),
        };
        plan.totals = totals_of(self, &plan);
        let report = check_plan(self, &plan, 1e-6);
        plan.violations = report.violations;
        plan.objective = objective_of(self, &plan);
        plan.status = if st.slack {
            PlanStatus::WithSlack
        } else if st.almost {
            PlanStatus::ReducedAccuracy
        } else {
            PlanStatus::Optimal
        };
        plan.binding = binding_of(st);
        plan
    }
}

/// The sparsity pattern and cones of a built problem: a solver can take new data in
/// place exactly when these are unchanged.
#[derive(PartialEq)]
pub(super) struct Shape {
    pub(super) n: usize,
    pub(super) a: (usize, Vec<usize>, Vec<usize>),
    pub(super) p: (Vec<usize>, Vec<usize>),
    pub(super) cones: Vec<SupportedConeT<f64>>,
}

impl Shape {
    fn of(b: &Built) -> Self {
        Self {
            n: b.n,
            a: (b.a.m, b.a.colptr.clone(), b.a.rowval.clone()),
            p: (b.p.colptr.clone(), b.p.rowval.clone()),
            cones: b.cones.clone(),
        }
    }
}

/// Re-solves a sequence of problems of one shape (the receding horizon of
/// [`crate::real_time`]) with one clarabel solver whose data are overwritten in place
/// (`update_P`, `update_q`, `update_A`, `update_b`) while the sparsity pattern and the
/// cones stay the same; a problem of another shape builds a new solver.
///
/// Only the relaxed hard problem goes through the kept solver. When it is not `Solved`
/// (infeasible: the slack re-solve is needed; reduced accuracy) or when a discrete
/// block group came out off its levels (rounding re-solves with other fixings), the
/// problem is handed to [`DispatchProblem::solve_with`] whole, so the plan is always
/// the one `solve_with` would give up to solver tolerance.
///
/// clarabel's equilibration is off in this solver, so that a solve with updated data
/// is the same computation as a fresh solve of the same data (the receding horizon is
/// reproducible interval by interval, which `gfems run --resume` relies on); the
/// problem is already scaled to per unit of the phase rating.
pub struct Resolver {
    opts: SolveOptions,
    kept: Option<(DefaultSolver<f64>, Shape)>,
    /// Solves whose data were updated in the kept solver.
    pub updated: usize,
    /// Solves that built a new kept solver (the first, or a new shape).
    pub rebuilt: usize,
    /// Solves handed to [`DispatchProblem::solve_with`].
    pub full: usize,
}

impl std::fmt::Debug for Resolver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Resolver")
            .field("updated", &self.updated)
            .field("rebuilt", &self.rebuilt)
            .field("full", &self.full)
            .finish()
    }
}

impl Resolver {
    /// A resolver with these options (the tolerances and limits of every solve).
    pub fn new(opts: SolveOptions) -> Self {
        Self {
            opts,
            kept: None,
            updated: 0,
            rebuilt: 0,
            full: 0,
        }
    }

    /// Solves `pr` (see the type's doc for which path it takes).
    pub fn solve(&mut self, pr: &DispatchProblem) -> Result<Plan, ProblemError> {
        pr.validate()?;
        let wall = Instant::now();
        let fixed = pr.initial_fixed();
        let built = build(pr, &fixed, false, None);
        let shape = Shape::of(&built);
        let stage_name = "relaxed (kept solver)";
        let setup = |e: String| ProblemError::Setup {
            stage: stage_name.into(),
            message: e,
        };
        let reuse = matches!(&self.kept, Some((_, s)) if *s == shape);
        if reuse {
            let (solver, _) = self.kept.as_mut().expect("kept");
            solver
                .update_P(&built.p.nzval)
                .and_then(|_| solver.update_q(&built.q))
                .and_then(|_| solver.update_A(&built.a.nzval))
                .and_then(|_| solver.update_b(&built.b))
                .map_err(|e| setup(e.to_string()))?;
            self.updated += 1;
        } else {
            // Refinement on: the voltage rows make the KKT systems of these small
            // horizons ill-conditioned (without it a third of them end short of
            // `Solved` and go to the full solve, which is dearer than refining).
            let settings = DefaultSettings::<f64> {
                presolve_enable: false,
                input_sparse_dropzeros: false,
                equilibrate_enable: false,
                ..settings_for(&self.opts, true)
            };
            let solver = solver_for(&built, settings).map_err(setup)?;
            self.kept = Some((solver, shape));
            self.rebuilt += 1;
        }
        let (solver, _) = self.kept.as_mut().expect("kept");
        let t0 = Instant::now();
        solver.solve();
        let sol = &solver.solution;
        if sol.status != SolverStatus::Solved {
            self.full += 1;
            return pr.solve_with(&self.opts);
        }
        let stats = Stats {
            statuses: vec![(stage_name.to_string(), format!("{:?}", sol.status))],
            iterations: sol.iterations,
            solve_time_s: t0.elapsed().as_secs_f64(),
            solves: 1,
            size: (built.n, built.b.len()),
        };
        let stage = Stage {
            built,
            x: sol.x.clone(),
            z: sol.z.clone(),
            almost: false,
            slack: false,
        };
        if self.opts.round_blocks {
            let shed = shed_values(pr, &stage);
            let upto = self.opts.round_first.unwrap_or(usize::MAX);
            let off_level = pr.block_groups().into_iter().any(|g| {
                let levels = pr.groups[g].shed.levels();
                shed[g]
                    .iter()
                    .take(upto)
                    .any(|&x| (nearest_level(&levels, x) - x).abs() >= 1e-7)
            });
            if off_level {
                self.full += 1;
                if self.opts.round_first.is_none() {
                    return pr.solve_with(&self.opts);
                }
                // Only the first intervals are rounded: from the kept solver's relaxed
                // solution, as `solve_with` rounds its own.
                return pr.round_and_plan(stage, pr.initial_fixed(), stats, wall, &self.opts, None);
            }
        }
        let mut plan = pr.plan_from(&stage, &stats, wall);
        if self.opts.round_blocks {
            pr.snap_levels(&mut plan, self.opts.round_first);
        }
        Ok(plan)
    }
}

/// Value of energy at the start of each interval: an extra kWh stored at boundary t
/// raises the right-hand side of interval t's dynamics row `e[t+1] - e[t] - ... = 0` (or
/// `e_init` for t = 0), so the objective falls by the row's multiplier.
pub(super) fn soc_values(st: &Stage) -> Vec<f64> {
    st.built
        .dyn_rows
        .iter()
        .map(|&r| SOC_VALUE_SIGN * st.z[r])
        .collect()
}

/// Sign of clarabel's equality multipliers against the objective's sensitivity.
pub(super) const SOC_VALUE_SIGN: f64 = 1.0;

pub(super) fn nearest_level(levels: &[f64], x: f64) -> f64 {
    let mut best = levels[0];
    for &l in levels {
        // Ties go to the lower level (serve more).
        if (l - x).abs() < (best - x).abs() - 1e-12 {
            best = l;
        }
    }
    best
}

pub(super) fn ceil_level(levels: &[f64], x: f64) -> f64 {
    levels
        .iter()
        .copied()
        .find(|&l| l >= x - 1e-7)
        .unwrap_or(levels[levels.len() - 1])
}

/// PUF of per-phase powers (kW) on a per-phase rating of `p_rated_kw`.
pub fn puf_of(p: &[f64; 3], p_rated_kw: f64) -> f64 {
    let avg = (p[0] + p[1] + p[2]) / 3.0;
    p.iter().map(|v| (v - avg).abs()).fold(0.0, f64::max) / p_rated_kw
}

pub(super) fn totals_of(pr: &DispatchProblem, plan: &Plan) -> Totals {
    let dt_h = pr.dt_h();
    let mut t = Totals::default();
    for i in 0..pr.intervals() {
        let d: f64 = pr
            .groups
            .iter()
            .map(|g| g.p_kw[i].iter().sum::<f64>())
            .sum();
        let s: f64 = plan.shed_kw[i].iter().sum();
        t.demand_kwh += d * dt_h;
        t.shed_kwh += s * dt_h;
        t.served_kwh += (d - s) * dt_h;
        t.pv_avail_kwh += pr.pv_avail_kw[i] * dt_h;
        t.curtailed_kwh += plan.curtail_kw[i] * dt_h;
        t.charged_kwh += plan.charge_kw[i] * dt_h;
        t.discharged_kwh += plan.discharge_kw[i] * dt_h;
    }
    t
}

/// The objective [`Rounding`] compares: [`objective_of`], without the checker's
/// findings on a plan solved without slack (a relaxed solve to 1e-6 can end some 1e-5 of
/// the capacity past an SOC bound, which the slack's price would count as hundreds).
fn rounding_objective(pr: &DispatchProblem, plan: &Plan) -> f64 {
    let o = objective_of(pr, plan);
    o.total()
        - if plan.status == PlanStatus::WithSlack {
            0.0
        } else {
            o.slack
        }
}

/// The [`Rounding`] of `rounded` against `relaxed` (both plans of `pr`'s kind).
fn rounding_of(
    pr: &DispatchProblem,
    relaxed: &Plan,
    rounded: &Plan,
    rounded_up: Vec<String>,
    intervals: Option<usize>,
) -> Rounding {
    let relaxed_objective = rounding_objective(pr, relaxed);
    let rounded_objective = rounding_objective(pr, rounded);
    Rounding {
        relaxed_objective,
        rounded_objective,
        relative_gap: (rounded_objective - relaxed_objective) / relaxed_objective.abs().max(1e-9),
        rounded_up,
        intervals,
    }
}

/// The objective of a plan, by term, in physical units (weights x kWh or kW; slack
/// penalty on the plan's violations of the slackable constraints).
pub fn objective_of(pr: &DispatchProblem, plan: &Plan) -> ObjectiveTerms {
    let dt_h = pr.dt_h();
    let w = &pr.weights;
    let mut o = ObjectiveTerms::default();
    for t in 0..pr.intervals() {
        for (g, grp) in pr.groups.iter().enumerate() {
            o.shed +=
                grp.priority * plan.shed_fraction[g][t] * grp.p_kw[t].iter().sum::<f64>() * dt_h;
        }
        o.curtail += w.curtail_per_kwh * plan.curtail_kw[t] * dt_h;
        o.throughput += w.throughput_per_kwh * (plan.charge_kw[t] + plan.discharge_kw[t]) * dt_h;
        let prev = if t == 0 {
            pr.initial_p_kw
        } else {
            Some(plan.p_kw[t - 1])
        };
        if let Some(prev) = prev {
            for k in 0..3 {
                let d = plan.p_kw[t][k] - prev[k];
                o.ramp += match w.ramp {
                    Ramp::None => 0.0,
                    Ramp::L1 { per_kw } => per_kw * d.abs(),
                    Ramp::Quadratic { per_kw2 } => per_kw2 * d * d,
                };
            }
        }
    }
    if let (Some(st), Some(e_end)) = (pr.soc_target, plan.soc_kwh.last()) {
        o.soc_target = st.per_kwh * (pr.bess.e_kwh * st.soc_pct / 100.0 - e_end).max(0.0);
    }
    let m = pr.slack_penalty();
    let pb = pr.bess.phase_rating_kva();
    for v in &plan.violations {
        o.slack += match v.constraint {
            ConstraintKind::SocMin | ConstraintKind::SocMax | ConstraintKind::TerminalSoc => {
                m * v.amount
            }
            ConstraintKind::Rating | ConstraintKind::Reserve => m * dt_h * v.amount,
            // PUF and sequence slack are in pu of their limit; one unit weighs like one
            // per-phase rating of power.
            ConstraintKind::Puf | ConstraintKind::Sequence => m * dt_h * v.amount * pb,
            // Voltage slack is in pu per interval, priced as in the problem.
            ConstraintKind::Voltage => m * dt_h * v.amount * pb,
            _ => 0.0,
        };
    }
    o
}

pub(super) fn binding_of(st: &Stage) -> Vec<Binding> {
    // A positive multiplier means the constraint is active (complementarity); the
    // multipliers of inactive rows are of the order of the solver tolerance.
    let tol_z = 1e-6;
    let mut out: Vec<Binding> = Vec::new();
    for &(row, meta) in &st.built.meta {
        let z = st.z[row];
        if z <= tol_z {
            continue;
        }
        let phase = meta.phase.map(|k| Phase::ALL[k]);
        if let Some(last) = out.last_mut() {
            if last.constraint == meta.kind
                && last.phase == phase
                && (last.last_interval == meta.t || last.last_interval + 1 == meta.t)
            {
                last.last_interval = meta.t;
                last.max_dual = last.max_dual.max(z);
                continue;
            }
        }
        out.push(Binding {
            constraint: meta.kind,
            phase,
            first_interval: meta.t,
            last_interval: meta.t,
            max_dual: z,
        });
    }
    // Rows are interleaved by interval; merge runs per (kind, phase).
    out.sort_by(|a, b| {
        (
            a.constraint.name(),
            a.phase.map(|p| p.index()),
            a.first_interval,
        )
            .cmp(&(
                b.constraint.name(),
                b.phase.map(|p| p.index()),
                b.first_interval,
            ))
    });
    let mut merged: Vec<Binding> = Vec::new();
    for b in out {
        if let Some(last) = merged.last_mut() {
            if last.constraint == b.constraint
                && last.phase == b.phase
                && b.first_interval <= last.last_interval + 1
            {
                last.last_interval = last.last_interval.max(b.last_interval);
                last.max_dual = last.max_dual.max(b.max_dual);
                continue;
            }
        }
        merged.push(b);
    }
    merged
}
