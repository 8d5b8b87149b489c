//! What changes inside a dispatch interval: the profiles' own within-interval variation,
//! as the margins and reserves the plans keep.
//!
//! A plan sees interval means; the plant runs on steps (`ems.plant_step_s`) that scatter
//! around them. From the step series of an interval `j = 0..n-1` of load `L_j` (kW), PV
//! available `G_j` (kW) and their means `L`, `G`:
//!
//! ```text
//! load rise    r_L = max_j (L_j - L) / L                 (relative)
//! PV drop      r_G = (G - min_j G_j) / G                 (relative; intervals with G above
//!                                                          5 % of the day's peak)
//! SOC dip      d   = max_j sum_{i<=j} (N_i - N) dt / eta_d     N_i = L_i - G_i  (kWh)
//! SOC rise     u   = max_j sum_{i<=j} (N - N_i) dt eta_c
//! ```
//!
//! Each is taken at the quantile `ems.reserve_quantile` over the window's intervals.
//! The plans use them as follows:
//! - **unbalance margin**: the step VUF rises with the unbalanced load, which rises with
//!   the load, so the plan's unbalance limit (PUF limit or sequence cone) is the limit
//!   divided by `1 + r_L`;
//! - **per-phase headroom** ([`crate::problem::Reserve`]): a real-time plan keeps room
//!   on each phase, within the inverter's short-time rating, for the load rising by
//!   `r_L` and the PV falling by `r_G` before the next dispatch;
//! - **SOC margins**: the stored energy between two interval ends follows the net load,
//!   not a straight line; the plan's SOC limits move inwards by `d` (low) and `u` (high).
//!
//! ```
//! use ems::variation::Variation;
//! // One interval of 5 steps: load steady at 100 kW, PV dipping from 50 to 20 kW.
//! let load = [100.0; 5];
//! let pv = [50.0, 50.0, 20.0, 50.0, 50.0];
//! let v = Variation::of_steps(&load, &pv, 5, 60.0, 1.0, (1.0, 1.0));
//! assert!(v.load_rise.abs() < 1e-12);
//! assert!((v.pv_drop - (44.0 - 20.0) / 44.0).abs() < 1e-12);
//! // Net load 50, 50, 80, 50, 50 around its mean 56: the running sum of the excess is
//! // -6, -12, +12, +6, 0 kW-steps, so the stored energy dips 12 kW x 1 min below the line.
//! let dip = 12.0 / 60.0;
//! assert!((v.soc_dip_kwh - dip).abs() < 1e-12);
//! ```

/// The within-interval variation of a day's profiles (module doc), at one quantile.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Variation {
    /// The quantile over the window's intervals, 0..=1.
    pub quantile: f64,
    /// Relative load rise above the interval mean.
    pub load_rise: f64,
    /// Relative PV drop below the interval mean.
    pub pv_drop: f64,
    /// Stored energy below the straight line between interval ends, kWh.
    pub soc_dip_kwh: f64,
    /// Stored energy above it, kWh.
    pub soc_rise_kwh: f64,
}

impl Variation {
    /// No variation (plans on interval means alone).
    pub fn none() -> Self {
        Self {
            quantile: 0.0,
            load_rise: 0.0,
            pv_drop: 0.0,
            soc_dip_kwh: 0.0,
            soc_rise_kwh: 0.0,
        }
    }

    /// From step series of load and PV available (kW, `steps` per interval of `step_s`
    /// each; a trailing partial interval is ignored), at `quantile`, with the battery's
    /// (charge, discharge) efficiencies.
    pub fn of_steps(
        load_kw: &[f64],
        pv_kw: &[f64],
        steps: usize,
        step_s: f64,
        quantile: f64,
        (eta_c, eta_d): (f64, f64),
    ) -> Self {
        let steps = steps.max(1);
        let n = load_kw.len().min(pv_kw.len()) / steps;
        let pv_peak = pv_kw.iter().copied().fold(0.0, f64::max);
        let dt_h = step_s / 3600.0;
        let mut rise = Vec::with_capacity(n);
        let mut drop = Vec::with_capacity(n);
        let mut dip = Vec::with_capacity(n);
        let mut up = Vec::with_capacity(n);
        for t in 0..n {
            let l = &load_kw[t * steps..(t + 1) * steps];
            let g = &pv_kw[t * steps..(t + 1) * steps];
            let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
            let (lm, gm) = (mean(l), mean(g));
            if lm > 0.0 {
                rise.push(l.iter().map(|x| (x - lm) / lm).fold(0.0, f64::max));
            }
            if gm > 0.05 * pv_peak && gm > 0.0 {
                drop.push(g.iter().map(|x| (gm - x) / gm).fold(0.0, f64::max));
            }
            let nm = lm - gm;
            let (mut acc, mut lo, mut hi) = (0.0f64, 0.0f64, 0.0f64);
            for (li, gi) in l.iter().zip(g) {
                acc += (li - gi - nm) * dt_h;
                lo = lo.max(acc);
                hi = hi.max(-acc);
            }
            dip.push(lo / eta_d);
            up.push(hi * eta_c);
        }
        Self {
            quantile,
            load_rise: quantile_of(&mut rise, quantile),
            pv_drop: quantile_of(&mut drop, quantile),
            soc_dip_kwh: quantile_of(&mut dip, quantile),
            soc_rise_kwh: quantile_of(&mut up, quantile),
        }
    }

    /// The factor on an unbalance limit that keeps the steps within it: `1 / (1 + r_L)`.
    pub fn unbalance_factor(&self) -> f64 {
        1.0 / (1.0 + self.load_rise)
    }
}

/// The `q`-quantile of `x` (the lower of the two neighbours, so that `q = 1` is the
/// largest and `q = 0` the smallest); 0 when empty.
pub fn quantile_of(x: &mut [f64], q: f64) -> f64 {
    if x.is_empty() {
        return 0.0;
    }
    x.sort_by(f64::total_cmp);
    let i = ((x.len() - 1) as f64 * q.clamp(0.0, 1.0)).ceil() as usize;
    x[i.min(x.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_order_statistics() {
        let mut x = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile_of(&mut x, 1.0), 5.0);
        assert_eq!(quantile_of(&mut x, 0.0), 1.0);
        assert_eq!(quantile_of(&mut x, 0.5), 3.0);
        assert_eq!(quantile_of(&mut x, 0.9), 5.0);
        assert_eq!(quantile_of(&mut [], 0.5), 0.0);
    }

    #[test]
    fn a_linear_ramp_has_its_half_span_as_rise_and_no_dip_beyond_its_triangle() {
        // Load ramping 90..110 over 5 steps: mean 100, rise 10 %.
        let load = [90.0, 95.0, 100.0, 105.0, 110.0];
        let v = Variation::of_steps(&load, &[0.0; 5], 5, 60.0, 1.0, (0.9, 0.9));
        assert!((v.load_rise - 0.1).abs() < 1e-12);
        // Cumulative (N - mean): -10, -15, -15, -10, 0 (x 1/60 kWh): no dip, the rise is
        // 15/60 kWh at eta_c.
        assert!(v.soc_dip_kwh.abs() < 1e-12);
        assert!((v.soc_rise_kwh - 15.0 / 60.0 * 0.9).abs() < 1e-12);
        assert_eq!(v.pv_drop, 0.0);
    }
}
