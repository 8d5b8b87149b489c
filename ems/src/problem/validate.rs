//! Validation of the problem data and accessors used by assembly and checking.

use super::*;
// ---------------------------------------------------------------------------------------
// Validation and accessors
// ---------------------------------------------------------------------------------------

pub(super) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ProblemError {
    ProblemError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

impl DispatchProblem {
    /// A problem with the cone rating, no PUF limit, no losses or feeder Q, default
    /// weights.
    pub fn new(dt_s: f64, groups: Vec<GroupSeries>, pv_avail_kw: Vec<f64>, bess: Bess) -> Self {
        Self {
            dt_s,
            start: None,
            groups,
            pv_avail_kw,
            loss_kw: Vec::new(),
            q_feeder_kvar: Vec::new(),
            loss_slope: Vec::new(),
            proximal_weight: 0.0,
            bess,
            rating: RatingModel::Cone,
            puf_max: None,
            puf_offset_kw: Vec::new(),
            puf_scale: Vec::new(),
            reserve: None,
            sequence: Vec::new(),
            weights: Weights::default(),
            initial_p_kw: None,
            shed_fixed: Vec::new(),
            soc_target: None,
            voltage: Vec::new(),
            vset: None,
        }
    }

    /// A problem from per-group demand ([`crate::groups::demand_from_profile`]) and PV
    /// available per interval (kW), with the defaults of [`DispatchProblem::new`].
    pub fn from_demand(
        dt_s: f64,
        demand: &[crate::groups::GroupDemand],
        pv_avail_kw: Vec<f64>,
        bess: Bess,
    ) -> Self {
        Self::new(
            dt_s,
            demand.iter().map(GroupSeries::from).collect(),
            pv_avail_kw,
            bess,
        )
    }

    /// Number of intervals.
    pub fn intervals(&self) -> usize {
        self.pv_avail_kw.len()
    }

    /// Demand served in interval `t` with each group's shed fraction `shed` (problem
    /// order): per phase, kW and kvar.
    pub fn served(&self, t: usize, shed: &[f64]) -> ([f64; 3], [f64; 3]) {
        let mut p = [0.0; 3];
        let mut q = [0.0; 3];
        for (g, x) in self.groups.iter().zip(shed) {
            for k in 0..3 {
                p[k] += (1.0 - x) * g.p_kw[t][k];
                q[k] += (1.0 - x) * g.q_kvar[t][k];
            }
        }
        (p, q)
    }

    /// Interval length, h.
    pub fn dt_h(&self) -> f64 {
        self.dt_s / 3600.0
    }

    /// Losses of interval t, phase k, kW (at the point they were taken at).
    pub fn loss(&self, t: usize, k: usize) -> f64 {
        self.loss_kw.get(t).map_or(0.0, |l| l[k])
    }

    /// The loss slope of interval t, if any.
    pub fn loss_slope_at(&self, t: usize) -> Option<&LossSlope> {
        self.loss_slope.get(t).and_then(|s| s.as_ref())
    }

    /// Losses (kW) and feeder reactive power (kvar) of interval t, phase k, at shed
    /// fractions `x` (per group), curtailment `c_kw` and set point `vset_pu`: the values
    /// at their point moved along [`DispatchProblem::loss_slope`].
    pub fn loss_at(
        &self,
        t: usize,
        k: usize,
        x: &dyn Fn(usize) -> f64,
        c_kw: f64,
        vset_pu: f64,
    ) -> (f64, f64) {
        let (dp, dq) = self
            .loss_slope_at(t)
            .map_or((0.0, 0.0), |s| s.delta(k, x, c_kw, vset_pu));
        (self.loss(t, k) + dp, self.q_feeder(t, k) + dq)
    }

    /// [`DispatchProblem::loss_at`] at a plan's decisions: shed fractions per group and
    /// interval, the interval's curtailment, and the set points per interval (empty, or
    /// none for `t`: the slope's own point).
    pub fn loss_at_plan(
        &self,
        t: usize,
        k: usize,
        shed: &[Vec<f64>],
        c_kw: f64,
        vset_pu: &[f64],
    ) -> (f64, f64) {
        let v = vset_pu
            .get(t)
            .copied()
            .or_else(|| self.loss_slope_at(t).map(|s| s.vset0_pu))
            .unwrap_or(0.0);
        self.loss_at(t, k, &|g| shed[g][t], c_kw, v)
    }

    /// The PUF limit of interval t (`puf_max` times its `puf_scale`), if any.
    pub fn puf_limit_at(&self, t: usize) -> Option<f64> {
        self.puf_max
            .map(|p| p * self.puf_scale.get(t).copied().unwrap_or(1.0))
    }

    /// What the PUF basis leaves out of phase k's power at interval t, kW.
    pub fn puf_offset(&self, t: usize, k: usize) -> f64 {
        self.puf_offset_kw.get(t).map_or(0.0, |l| l[k])
    }

    /// The phase powers a PUF is taken of at interval t, kW: `p_kw - puf_offset_kw`.
    pub fn puf_powers(&self, t: usize, p_kw: &[f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|k| p_kw[k] - self.puf_offset(t, k))
    }

    /// Feeder reactive consumption of interval t, phase k, kvar.
    pub fn q_feeder(&self, t: usize, k: usize) -> f64 {
        self.q_feeder_kvar.get(t).map_or(0.0, |l| l[k])
    }

    /// The sequence cone of interval t, if any.
    pub fn sequence_at(&self, t: usize) -> Option<&SequenceCone> {
        match self.sequence.len() {
            0 => None,
            1 => Some(&self.sequence[0]),
            _ => self.sequence.get(t),
        }
    }

    /// Slack penalty in use (explicit or 1000 x the largest weight, at least 1000).
    pub fn slack_penalty(&self) -> f64 {
        self.weights.slack_per_kwh.unwrap_or_else(|| {
            let w = self
                .groups
                .iter()
                .map(|g| g.priority)
                .fold(self.weights.curtail_per_kwh, f64::max)
                .max(self.weights.throughput_per_kwh)
                .max(1.0);
            1000.0 * w
        })
    }

    /// Serialise the inputs as JSON (what `bench/highs_lp.py` and
    /// `bench/cvxpy_dispatch.py` rebuild the problem from).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain data serialises")
    }

    /// Read a problem written by [`DispatchProblem::to_json`].
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// Check lengths, signs and ranges of every input.
    pub fn validate(&self) -> Result<(), ProblemError> {
        let t = self.intervals();
        if t == 0 {
            return Err(invalid("pv_avail_kw", "no intervals"));
        }
        for (ti, rows) in self.voltage.iter().enumerate() {
            for (ri, r) in rows.iter().enumerate() {
                let ok = r.d_shed.len() == self.groups.len()
                    && r.x0.len() == self.groups.len()
                    && [
                        r.v0_pu,
                        r.c0_kw,
                        r.d_curtail,
                        r.vset0_pu,
                        r.d_vset,
                        r.lo_pu,
                        r.hi_pu,
                    ]
                    .iter()
                    .chain(&r.d_shed)
                    .chain(&r.x0)
                    .all(|v| v.is_finite())
                    && r.lo_pu < r.hi_pu;
                if !ok {
                    return Err(invalid(
                        format!("voltage[{ti}][{ri}] ({})", r.node),
                        "needs one finite sensitivity and one point per group and lo_pu < hi_pu",
                    ));
                }
            }
        }
        if !(self.proximal_weight.is_finite() && self.proximal_weight >= 0.0) {
            return Err(invalid(
                "proximal_weight",
                format!("must be finite and >= 0, is {}", self.proximal_weight),
            ));
        }
        if !self.loss_slope.is_empty() && self.loss_slope.len() != self.intervals() {
            return Err(invalid(
                "loss_slope",
                format!(
                    "has {} intervals, the problem {}",
                    self.loss_slope.len(),
                    self.intervals()
                ),
            ));
        }
        for (t, sl) in self.loss_slope.iter().enumerate() {
            let Some(sl) = sl else { continue };
            let n = self.groups.len();
            let ok = sl.x0.len() == n
                && sl.dp_shed_kw.len() == n
                && sl.dq_shed_kvar.len() == n
                && [sl.c0_kw, sl.vset0_pu]
                    .iter()
                    .chain(&sl.x0)
                    .chain(sl.dp_shed_kw.iter().flatten())
                    .chain(sl.dq_shed_kvar.iter().flatten())
                    .chain(&sl.dp_curtail)
                    .chain(&sl.dq_curtail)
                    .chain(&sl.dp_vset_kw)
                    .chain(&sl.dq_vset_kvar)
                    .all(|v| v.is_finite());
            if !ok {
                return Err(invalid(
                    format!("loss_slope[{t}]"),
                    format!("needs finite slopes and one point and slope per group ({n})"),
                ));
            }
        }
        if let Some(v) = self.vset {
            if !(v.min_pu.is_finite()
                && v.max_pu.is_finite()
                && v.min_pu <= v.max_pu
                && v.per_pu2 >= 0.0)
            {
                return Err(invalid("vset", "needs min_pu <= max_pu and per_pu2 >= 0"));
            }
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(invalid("dt_s", format!("{} must be positive", self.dt_s)));
        }
        for (i, v) in self.pv_avail_kw.iter().enumerate() {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(invalid(
                    format!("pv_avail_kw[{i}]"),
                    format!("{v} must be >= 0"),
                ));
            }
        }
        for (name, v) in [
            ("loss_kw", &self.loss_kw),
            ("q_feeder_kvar", &self.q_feeder_kvar),
            ("puf_offset_kw", &self.puf_offset_kw),
        ] {
            if !v.is_empty() && v.len() != t {
                return Err(invalid(
                    name,
                    format!("{} intervals, expected {t} (or none)", v.len()),
                ));
            }
            for (i, x) in v.iter().enumerate() {
                if x.iter().any(|y| !y.is_finite()) {
                    return Err(invalid(format!("{name}[{i}]"), "not finite"));
                }
            }
        }
        if self.groups.is_empty() {
            return Err(invalid("groups", "no load groups"));
        }
        for (gi, g) in self.groups.iter().enumerate() {
            let f = |s: &str| format!("groups[{gi}] ({}).{s}", g.name);
            if g.p_kw.len() != t || g.q_kvar.len() != t {
                return Err(invalid(
                    f("p_kw/q_kvar"),
                    format!(
                        "{}/{} intervals, expected {t}",
                        g.p_kw.len(),
                        g.q_kvar.len()
                    ),
                ));
            }
            if !(g.priority.is_finite() && g.priority >= 0.0) {
                return Err(invalid(
                    f("priority"),
                    format!("{} must be >= 0", g.priority),
                ));
            }
            for (i, p) in g.p_kw.iter().enumerate() {
                if p.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(invalid(
                        f(&format!("p_kw[{i}]")),
                        format!("{p:?} must be >= 0"),
                    ));
                }
            }
            for (i, q) in g.q_kvar.iter().enumerate() {
                if q.iter().any(|v| !v.is_finite()) {
                    return Err(invalid(f(&format!("q_kvar[{i}]")), "not finite"));
                }
            }
            match &g.shed {
                ShedMode::Continuous { max_fraction } => {
                    if !(0.0..=1.0).contains(max_fraction) {
                        return Err(invalid(
                            f("shed.max_fraction"),
                            format!("{max_fraction} outside 0..=1"),
                        ));
                    }
                }
                ShedMode::Blocks { sizes } => {
                    if sizes.is_empty()
                        || sizes.len() > crate::groups::MAX_BLOCKS
                        || sizes.iter().any(|s| !(s.is_finite() && *s > 0.0))
                        || sizes.iter().sum::<f64>() > 1.0 + 1e-9
                    {
                        return Err(invalid(
                            f("shed.sizes"),
                            format!(
                                "{sizes:?}: 1 to {} positive blocks summing to <= 1",
                                crate::groups::MAX_BLOCKS
                            ),
                        ));
                    }
                }
            }
        }
        let b = &self.bess;
        if !(b.s_kva.is_finite() && b.s_kva > 0.0) {
            return Err(invalid(
                "bess.s_kva",
                format!("{} must be positive", b.s_kva),
            ));
        }
        if !(b.e_kwh.is_finite() && b.e_kwh > 0.0) {
            return Err(invalid(
                "bess.e_kwh",
                format!("{} must be positive", b.e_kwh),
            ));
        }
        if !(0.0 <= b.soc_min_pct && b.soc_min_pct < b.soc_max_pct && b.soc_max_pct <= 100.0) {
            return Err(invalid(
                "bess.soc_min_pct/soc_max_pct",
                format!("need 0 <= {} < {} <= 100", b.soc_min_pct, b.soc_max_pct),
            ));
        }
        // A measured initial SOC may lie outside the bounds (they hold from the first
        // interval's end on), not outside the battery.
        if !(0.0..=100.0).contains(&b.soc_initial_pct) {
            return Err(invalid(
                "bess.soc_initial_pct",
                format!("{} outside 0..=100", b.soc_initial_pct),
            ));
        }
        if let TerminalSoc::AtLeast { soc_pct } | TerminalSoc::Exactly { soc_pct } = b.terminal {
            if !(0.0..=100.0).contains(&soc_pct) {
                return Err(invalid(
                    "bess.terminal.soc_pct",
                    format!("{soc_pct} outside 0..=100"),
                ));
            }
        }
        for (name, eta) in [
            ("bess.eta_charge", b.eta_charge),
            ("bess.eta_discharge", b.eta_discharge),
        ] {
            if !(eta > 0.0 && eta <= 1.0) {
                return Err(invalid(name, format!("{eta} outside (0, 1]")));
            }
        }
        if let RatingModel::Polygon { sides } = self.rating {
            if sides < 4 {
                return Err(invalid("rating.sides", format!("{sides} < 4")));
            }
        }
        if let Some(puf) = self.puf_max {
            if !(puf.is_finite() && puf > 0.0) {
                return Err(invalid("puf_max", format!("{puf} must be positive")));
            }
        }
        if self
            .puf_scale
            .iter()
            .any(|f| !(f.is_finite() && *f > 0.0 && *f <= 1.0))
        {
            return Err(invalid("puf_scale", "every factor must be within (0, 1]"));
        }
        if let Some(r) = &self.reserve {
            for (name, v) in [
                ("reserve.load_rise", r.load_rise),
                ("reserve.pv_drop", r.pv_drop),
            ] {
                if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                    return Err(invalid(name, format!("{v} outside 0..=10")));
                }
            }
            if !(r.s_phase_kva.is_finite() && r.s_phase_kva > 0.0) {
                return Err(invalid(
                    "reserve.s_phase_kva",
                    format!("{} must be positive", r.s_phase_kva),
                ));
            }
        }
        if !(self.sequence.len() <= 1 || self.sequence.len() == t) {
            return Err(invalid(
                "sequence",
                format!("{} cones; give 0, 1 or {t}", self.sequence.len()),
            ));
        }
        for (i, s) in self.sequence.iter().enumerate() {
            if s.rows.is_empty() || s.rows.len() != s.offset.len() {
                return Err(invalid(
                    format!("sequence[{i}]"),
                    "rows and offset must be non-empty and equally long",
                ));
            }
            if !(s.bound.is_finite() && s.bound >= 0.0)
                || s.rows
                    .iter()
                    .flatten()
                    .chain(&s.offset)
                    .any(|v| !v.is_finite())
            {
                return Err(invalid(
                    format!("sequence[{i}]"),
                    "non-finite data or negative bound",
                ));
            }
        }
        if !self.shed_fixed.is_empty() && self.shed_fixed.len() != self.groups.len() {
            return Err(invalid(
                "shed_fixed",
                format!(
                    "{} groups, expected {} (or none)",
                    self.shed_fixed.len(),
                    self.groups.len()
                ),
            ));
        }
        for (gi, row) in self.shed_fixed.iter().enumerate() {
            if !row.is_empty() && row.len() != t {
                return Err(invalid(
                    format!("shed_fixed[{gi}]"),
                    format!("{} intervals, expected {t} (or none)", row.len()),
                ));
            }
            let g = &self.groups[gi];
            let hi = if g.critical {
                0.0
            } else {
                g.shed.max_fraction()
            };
            for (i, v) in row.iter().enumerate() {
                if let Some(v) = v {
                    if !(v.is_finite() && (0.0..=hi + 1e-12).contains(v)) {
                        return Err(invalid(
                            format!("shed_fixed[{gi}][{i}] ({})", g.name),
                            format!("{v} outside 0..={hi}"),
                        ));
                    }
                }
            }
        }
        if let Some(st) = self.soc_target {
            if !((0.0..=100.0).contains(&st.soc_pct) && st.per_kwh.is_finite() && st.per_kwh >= 0.0)
            {
                return Err(invalid(
                    "soc_target",
                    format!(
                        "soc_pct {} must be in 0..=100 and per_kwh {} >= 0",
                        st.soc_pct, st.per_kwh
                    ),
                ));
            }
        }
        let w = &self.weights;
        for (name, v) in [
            ("weights.curtail_per_kwh", w.curtail_per_kwh),
            ("weights.throughput_per_kwh", w.throughput_per_kwh),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(name, format!("{v} must be >= 0")));
            }
        }
        match w.ramp {
            Ramp::None => {}
            Ramp::L1 { per_kw: v } | Ramp::Quadratic { per_kw2: v } => {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(invalid("weights.ramp", format!("{v} must be >= 0")));
                }
            }
        }
        if let Some(s) = w.slack_per_kwh {
            if !(s.is_finite() && s > 0.0) {
                return Err(invalid(
                    "weights.slack_per_kwh",
                    format!("{s} must be positive"),
                ));
            }
        }
        let eta = b.eta_charge * b.eta_discharge;
        let need = w.curtail_per_kwh * (1.0 - eta) / (1.0 + eta);
        if eta < 1.0 && w.curtail_per_kwh > 0.0 && w.throughput_per_kwh <= need {
            return Err(invalid(
                "weights.throughput_per_kwh",
                format!(
                    "{} must exceed curtail_per_kwh (1 - eta_c eta_d)/(1 + eta_c eta_d) = {need} so that charging and discharging at once never pays",
                    w.throughput_per_kwh
                ),
            ));
        }
        Ok(())
    }
}
