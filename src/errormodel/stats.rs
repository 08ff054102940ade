//! Statistics of the error model: pdfs tabulated on uniform grids (convolution, scaling,
//! CDF, quantiles), the normal CDF, the Kolmogorov–Smirnov distance and its asymptotic
//! p-value, the chi-square statistic with the survival function and quantiles of the
//! chi-square law, P-P and Q-Q points, and the paper's Table 1.

use serde::Serialize;

/// A pdf tabulated at `x0 + k·dx`, k = 0..p.len(); zero outside. A single point is a Dirac
/// delta at `x0` (a zero σ).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GridPdf {
    /// First abscissa.
    pub x0: f64,
    /// Spacing.
    pub dx: f64,
    /// Density values.
    pub p: Vec<f64>,
}

impl GridPdf {
    /// A Dirac delta at `x`.
    pub fn delta(x: f64) -> Self {
        GridPdf {
            x0: x,
            dx: 0.0,
            p: vec![1.0],
        }
    }

    /// `f` tabulated at `n` points over [lo, hi], normalised to integrate to 1.
    pub fn from_fn(lo: f64, hi: f64, n: usize, f: impl Fn(f64) -> f64) -> Self {
        let n = n.max(2);
        let dx = (hi - lo) / (n - 1) as f64;
        let p = (0..n).map(|k| f(lo + k as f64 * dx).max(0.0)).collect();
        let mut g = GridPdf { x0: lo, dx, p };
        g.normalise();
        g
    }

    /// Whether this is a delta.
    pub fn is_delta(&self) -> bool {
        self.p.len() == 1
    }

    /// Last abscissa.
    pub fn x1(&self) -> f64 {
        self.x0 + (self.p.len() - 1) as f64 * self.dx
    }

    /// Abscissa of point k.
    pub fn x(&self, k: usize) -> f64 {
        self.x0 + k as f64 * self.dx
    }

    /// Scales the values so that the trapezoid integral is 1.
    pub fn normalise(&mut self) {
        if self.is_delta() {
            return;
        }
        let s = self.integral();
        if s > 0.0 {
            for v in &mut self.p {
                *v /= s;
            }
        }
    }

    /// Trapezoid integral.
    pub fn integral(&self) -> f64 {
        if self.is_delta() {
            return 1.0;
        }
        let n = self.p.len();
        self.dx * (self.p.iter().sum::<f64>() - 0.5 * (self.p[0] + self.p[n - 1]))
    }

    /// Density at `x` by Catmull–Rom cubic interpolation (0 outside the grid, clamped at 0).
    /// Linear interpolation would bias a smooth peak down by f''·dx²/8 and so widen every pdf
    /// resampled through it; the cubic's error is O(dx⁴).
    pub fn pdf(&self, x: f64) -> f64 {
        if self.is_delta() {
            return 0.0;
        }
        let t = (x - self.x0) / self.dx;
        let n = self.p.len();
        if !(t >= 0.0) || t > (n - 1) as f64 {
            return 0.0;
        }
        let k = (t as usize).min(n - 2);
        let f = t - k as f64;
        let at = |i: isize| -> f64 {
            if i < 0 || i as usize >= n {
                0.0
            } else {
                self.p[i as usize]
            }
        };
        let k = k as isize;
        let (p0, p1, p2, p3) = (at(k - 1), at(k), at(k + 1), at(k + 2));
        let v = p1
            + 0.5
                * f
                * (p2 - p0
                    + f * (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3 + f * (3.0 * (p1 - p2) + p3 - p0)));
        v.max(0.0)
    }

    /// Mean (trapezoid).
    pub fn mean(&self) -> f64 {
        if self.is_delta() {
            return self.x0;
        }
        self.moment(|x| x)
    }

    /// Variance (trapezoid).
    pub fn variance(&self) -> f64 {
        if self.is_delta() {
            return 0.0;
        }
        let m = self.mean();
        self.moment(|x| (x - m) * (x - m))
    }

    fn moment(&self, g: impl Fn(f64) -> f64) -> f64 {
        let n = self.p.len();
        let s: f64 = (0..n).map(|k| self.p[k] * g(self.x(k))).sum();
        self.dx * (s - 0.5 * (self.p[0] * g(self.x0) + self.p[n - 1] * g(self.x1())))
    }

    /// Cumulative integral at every grid point (trapezoid), ending at ≈1.
    pub fn cumulative(&self) -> Vec<f64> {
        let mut c = Vec::with_capacity(self.p.len());
        let mut s = 0.0;
        c.push(0.0);
        for k in 1..self.p.len() {
            s += 0.5 * self.dx * (self.p[k - 1] + self.p[k]);
            c.push(s);
        }
        c
    }

    /// CDF at `x` (exact for the piecewise-linear density).
    pub fn cdf(&self, x: f64) -> f64 {
        if self.is_delta() {
            return if x >= self.x0 { 1.0 } else { 0.0 };
        }
        if x <= self.x0 {
            return 0.0;
        }
        if x >= self.x1() {
            return 1.0;
        }
        let t = (x - self.x0) / self.dx;
        let k = (t as usize).min(self.p.len() - 2);
        let f = t - k as f64;
        let c: f64 = if k == 0 {
            0.0
        } else {
            self.dx * (self.p[..=k].iter().sum::<f64>() - 0.5 * (self.p[0] + self.p[k]))
        };
        let (a, b) = (self.p[k], self.p[k + 1]);
        (c + self.dx * (a * f + 0.5 * (b - a) * f * f)).clamp(0.0, 1.0)
    }

    /// Quantile by bisection on the CDF.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.is_delta() {
            return self.x0;
        }
        let (mut lo, mut hi) = (self.x0, self.x1());
        for _ in 0..60 {
            let m = 0.5 * (lo + hi);
            if self.cdf(m) < q {
                lo = m;
            } else {
                hi = m;
            }
        }
        0.5 * (lo + hi)
    }

    /// The pdf of `s·X` (s ≠ 0), or the delta at 0 for s = 0.
    pub fn scaled(&self, s: f64) -> GridPdf {
        if s == 0.0 {
            return GridPdf::delta(0.0);
        }
        if self.is_delta() {
            return GridPdf::delta(s * self.x0);
        }
        let a = s.abs();
        let mut p: Vec<f64> = self.p.iter().map(|v| v / a).collect();
        let x0 = if s > 0.0 {
            s * self.x0
        } else {
            p.reverse();
            s * self.x1()
        };
        GridPdf {
            x0,
            dx: a * self.dx,
            p,
        }
    }

    /// Resampled to `n` points over [lo, hi] (linear interpolation), renormalised.
    pub fn resampled(&self, lo: f64, hi: f64, n: usize) -> GridPdf {
        if self.is_delta() {
            return self.clone();
        }
        GridPdf::from_fn(lo, hi, n, |x| self.pdf(x))
    }

    /// The pdf of X + Y for independent X (self) and Y (`other`), by direct discrete
    /// convolution on a common spacing (the finer of the two), resampled to `n` points over
    /// the full support of the sum.
    pub fn convolve(&self, other: &GridPdf, n: usize) -> GridPdf {
        if self.is_delta() {
            return GridPdf {
                x0: other.x0 + self.x0,
                ..other.clone()
            };
        }
        if other.is_delta() {
            return GridPdf {
                x0: self.x0 + other.x0,
                ..self.clone()
            };
        }
        let dx = self.dx.min(other.dx);
        let on = |g: &GridPdf| -> GridPdf {
            if g.dx == dx {
                return g.clone();
            }
            let m = ((g.x1() - g.x0) / dx).ceil() as usize + 1;
            GridPdf::from_fn(g.x0, g.x0 + (m - 1) as f64 * dx, m, |x| g.pdf(x))
        };
        let (a, b) = (on(self), on(other));
        let mut c = vec![0.0; a.p.len() + b.p.len() - 1];
        for (i, &va) in a.p.iter().enumerate() {
            if va == 0.0 {
                continue;
            }
            // An axpy over a slice, which the compiler vectorizes.
            for (cj, &vb) in c[i..i + b.p.len()].iter_mut().zip(&b.p) {
                *cj += va * vb;
            }
        }
        let mut g = GridPdf {
            x0: a.x0 + b.x0,
            dx,
            p: c,
        };
        g.normalise();
        if g.p.len() > n {
            let (lo, hi) = (g.x0, g.x1());
            g = g.resampled(lo, hi, n);
        }
        g
    }
}

/// Standard normal CDF Φ(x).
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

/// Normal pdf with mean `m` and σ `s`.
pub fn normal_pdf(x: f64, m: f64, s: f64) -> f64 {
    let z = (x - m) / s;
    (-0.5 * z * z).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
}

/// The Kolmogorov–Smirnov distance sup |F_n − F| of `sample` against the CDF `cdf`.
/// `sample` is sorted in place.
pub fn ks_distance(sample: &mut [f64], cdf: impl Fn(f64) -> f64) -> f64 {
    sample.sort_by(f64::total_cmp);
    let n = sample.len() as f64;
    let mut d: f64 = 0.0;
    for (i, &x) in sample.iter().enumerate() {
        let f = cdf(x);
        d = d.max((i as f64 + 1.0) / n - f).max(f - i as f64 / n);
    }
    d
}

/// The two-sample Kolmogorov–Smirnov distance of two sorted samples.
pub fn ks_distance_two(a: &[f64], b: &[f64]) -> f64 {
    let (mut i, mut j, mut d) = (0usize, 0usize, 0f64);
    let (na, nb) = (a.len() as f64, b.len() as f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / na - j as f64 / nb).abs());
    }
    d
}

/// Asymptotic p-value of a KS distance `d` from `n` samples (Kolmogorov's series with
/// Stephens' small-sample correction λ = (√n + 0.12 + 0.11/√n)·d).
pub fn ks_p_value(d: f64, n: usize) -> f64 {
    let sn = (n as f64).sqrt();
    let lambda = (sn + 0.12 + 0.11 / sn) * d;
    if lambda < 0.2 {
        return 1.0;
    }
    let mut s = 0.0;
    for k in 1..=100 {
        let kf = k as f64;
        let t = 2.0 * (-2.0 * kf * kf * lambda * lambda).exp();
        s += if k % 2 == 1 { t } else { -t };
        if t < 1e-16 {
            break;
        }
    }
    s.clamp(0.0, 1.0)
}

/// The KS distance that `n` samples of the true law exceed with probability `alpha`
/// (asymptotic: √(−ln(α/2)/2)/√n).
pub fn ks_critical(n: usize, alpha: f64) -> f64 {
    (-(alpha / 2.0).ln() / 2.0).sqrt() / (n as f64).sqrt()
}

/// Pearson's chi-square Σ (O_i − E_i)²/E_i.
pub fn chi_square(observed: &[f64], expected: &[f64]) -> f64 {
    observed
        .iter()
        .zip(expected)
        .map(|(o, e)| (o - e) * (o - e) / e)
        .sum()
}

/// P(χ²_k > x) for an integer number of degrees of freedom k ≥ 1, by the recursion
/// Q(x; k + 2) = Q(x; k) + (x/2)^{k/2} e^{−x/2} / Γ(k/2 + 1) from Q(x; 1) = erfc(√(x/2)) and
/// Q(x; 2) = e^{−x/2}.
pub fn chi_square_sf(x: f64, dof: u32) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let h = 0.5 * x;
    let (mut q, mut k, mut term) = if dof % 2 == 1 {
        // term = (x/2)^{1/2} e^{-x/2} / Γ(3/2)
        (
            libm::erfc(h.sqrt()),
            1u32,
            h.sqrt() * (-h).exp() / (0.5 * std::f64::consts::PI.sqrt()),
        )
    } else {
        // term = (x/2) e^{-x/2} / Γ(2)
        ((-h).exp(), 2u32, h * (-h).exp())
    };
    while k < dof {
        q += term;
        k += 2;
        // The next term, (x/2)^{k/2} e^{−x/2} / Γ(k/2 + 1) for the advanced k, is the last
        // one times (x/2) / (k/2), since Γ(k/2 + 1) = (k/2)·Γ(k/2).
        term *= h / (0.5 * k as f64);
    }
    q.clamp(0.0, 1.0)
}

/// The value χ²_{α,k} that the chi-square law with k degrees of freedom exceeds with
/// probability α (bisection on [`chi_square_sf`]).
pub fn chi_square_critical(alpha: f64, dof: u32) -> f64 {
    let (mut lo, mut hi) = (0.0, 10.0 * dof as f64 + 100.0);
    for _ in 0..100 {
        let m = 0.5 * (lo + hi);
        if chi_square_sf(m, dof) > alpha {
            lo = m;
        } else {
            hi = m;
        }
    }
    0.5 * (lo + hi)
}

/// Table 1 of paper 000: observed O_i and expected E_i frequencies of the 50 measurements of
/// E1 in the nine class intervals (−∞, 2.622), [2.622, 2.627), …, [2.657, ∞) mm.
pub const TABLE1_OBSERVED: [f64; 9] = [3.0, 3.0, 5.0, 9.0, 11.0, 8.0, 5.0, 3.0, 3.0];
/// Table 1's expected frequencies.
pub const TABLE1_EXPECTED: [f64; 9] = [1.40, 2.77, 4.71, 7.31, 9.12, 9.12, 7.31, 4.71, 3.54];
/// The chi-square the paper prints for Table 1.
pub const TABLE1_PRINTED_CHI2: f64 = 4.226;
/// The paper's critical value χ²_{0.05,6}.
pub const TABLE1_PRINTED_CRITICAL: f64 = 12.59;
/// Degrees of freedom of the paper's test: 9 classes − 2 estimated parameters − 1.
pub const TABLE1_DOF: u32 = 6;

/// Table 1 recomputed.
#[derive(Clone, Debug, Serialize)]
pub struct Table1 {
    /// Observed counts per class.
    pub observed: Vec<f64>,
    /// Expected counts per class.
    pub expected: Vec<f64>,
    /// Σ (O − E)²/E per class.
    pub terms: Vec<f64>,
    /// Σ (O − E)²/E.
    pub chi_square: f64,
    /// The chi-square the paper prints.
    pub printed_chi_square: f64,
    /// Degrees of freedom.
    pub dof: u32,
    /// χ²_{0.05,6} computed.
    pub critical: f64,
    /// The critical value the paper prints.
    pub printed_critical: f64,
    /// P(χ²_6 > chi_square).
    pub p_value: f64,
    /// Σ O_i and Σ E_i.
    pub observed_total: f64,
    /// Σ E_i.
    pub expected_total: f64,
}

/// Recomputes Table 1's chi-square from its printed frequencies.
pub fn table1() -> Table1 {
    let terms: Vec<f64> = TABLE1_OBSERVED
        .iter()
        .zip(&TABLE1_EXPECTED)
        .map(|(o, e)| (o - e) * (o - e) / e)
        .collect();
    let chi = terms.iter().sum();
    Table1 {
        observed: TABLE1_OBSERVED.to_vec(),
        expected: TABLE1_EXPECTED.to_vec(),
        terms,
        chi_square: chi,
        printed_chi_square: TABLE1_PRINTED_CHI2,
        dof: TABLE1_DOF,
        critical: chi_square_critical(0.05, TABLE1_DOF),
        printed_critical: TABLE1_PRINTED_CRITICAL,
        p_value: chi_square_sf(chi, TABLE1_DOF),
        observed_total: TABLE1_OBSERVED.iter().sum(),
        expected_total: TABLE1_EXPECTED.iter().sum(),
    }
}

/// A chi-square goodness-of-fit test of a sample against a model CDF in the paper's manner:
/// `classes` intervals of width `width` centred on `centre`, the outer two open-ended.
#[derive(Clone, Debug, Serialize)]
pub struct ChiSquareTest {
    /// Inner class edges.
    pub edges: Vec<f64>,
    /// Observed counts per class.
    pub observed: Vec<f64>,
    /// Expected counts per class.
    pub expected: Vec<f64>,
    /// Σ (O − E)²/E.
    pub chi_square: f64,
    /// Degrees of freedom.
    pub dof: u32,
    /// χ² exceeded with probability 0.05 at these degrees of freedom.
    pub critical_0_05: f64,
    /// P(χ² > chi_square).
    pub p_value: f64,
}

/// Runs [`ChiSquareTest`]; `estimated` parameters reduce the degrees of freedom as in the
/// paper (classes − estimated − 1).
pub fn chi_square_test(
    sample: &[f64],
    cdf: impl Fn(f64) -> f64,
    centre: f64,
    width: f64,
    classes: usize,
    estimated: u32,
) -> ChiSquareTest {
    let first = centre - 0.5 * width * (classes - 2) as f64;
    let edges: Vec<f64> = (0..classes - 1).map(|k| first + k as f64 * width).collect();
    let n = sample.len() as f64;
    let mut observed = vec![0.0; classes];
    for &x in sample {
        let k = edges.iter().filter(|&&e| x >= e).count();
        observed[k] += 1.0;
    }
    let mut expected = Vec::with_capacity(classes);
    let mut prev = 0.0;
    for &e in &edges {
        let c = cdf(e);
        expected.push(n * (c - prev));
        prev = c;
    }
    expected.push(n * (1.0 - prev));
    let expected: Vec<f64> = expected.into_iter().map(|e| e.max(1e-9)).collect();
    let chi = chi_square(&observed, &expected);
    let dof = (classes as u32).saturating_sub(estimated + 1).max(1);
    ChiSquareTest {
        edges,
        observed,
        expected,
        chi_square: chi,
        dof,
        critical_0_05: chi_square_critical(0.05, dof),
        p_value: chi_square_sf(chi, dof),
    }
}

/// P-P points (F_model(x_(i)), (i − 0.5)/n) of a sorted sample.
pub fn pp_points(sorted: &[f64], cdf: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    let n = sorted.len() as f64;
    sorted
        .iter()
        .enumerate()
        .map(|(i, &x)| (cdf(x), (i as f64 + 0.5) / n))
        .collect()
}

/// Q-Q points (model quantile of (i − 0.5)/n, x_(i)) of a sorted sample.
pub fn qq_points(sorted: &[f64], quantile: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
    let n = sorted.len() as f64;
    sorted
        .iter()
        .enumerate()
        .map(|(i, &x)| (quantile((i as f64 + 0.5) / n), x))
        .collect()
}

/// Mean and standard deviation (n − 1) of a sample.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let m = v.iter().sum::<f64>() / n;
    let s2 = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, s2.sqrt())
}
