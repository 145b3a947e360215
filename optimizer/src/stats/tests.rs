//! Checks of the statistics module: cases small enough to work out by hand, and properties
//! any correct repeated-measures ANOVA has. The published reference cases are in
//! optimizer/tests/rm_anova_golden.rs.

use nalgebra::DMatrix;

use super::*;

fn close(a: f64, b: f64, rel: f64) -> bool {
    a == b || (a - b).abs() <= rel * a.abs().max(b.abs()).max(f64::MIN_POSITIVE)
}

fn assert_close(a: f64, b: f64, rel: f64, what: &str) {
    assert!(close(a, b, rel), "{what}: {a} vs {b} (relative {:.3e})", (a - b).abs() / a.abs().max(b.abs()));
}

fn one_way(levels: usize, rows: &[Vec<f64>]) -> RmDesign {
    RmDesign::from_wide(vec![Factor::numbered("A", levels)], rows).unwrap()
}

/// A small deterministic generator (xorshift64*) so property checks need no dependency.
struct Xorshift(u64);

impl Xorshift {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Values with subject effects and correlated cells, so sphericity is violated to
    /// varying degrees.
    fn design(&mut self, counts: &[usize], n: usize) -> RmDesign {
        let factors: Vec<Factor> =
            counts.iter().enumerate().map(|(i, &c)| Factor::numbered(format!("F{i}"), c)).collect();
        let cells: usize = counts.iter().product();
        let rows: Vec<Vec<f64>> = (0..n)
            .map(|_| {
                let subject = 10.0 * self.uniform();
                let slope = self.uniform() * 3.0;
                (0..cells).map(|c| subject + slope * (c as f64).sqrt() + self.uniform() + (c % 3) as f64).collect()
            })
            .collect();
        RmDesign::from_wide(factors, &rows).unwrap()
    }
}

#[test]
fn two_levels_three_subjects_f_is_the_squared_paired_t() {
    // Differences level 2 − level 1: 2, 3, 0; mean 5/3, variance ((1/3)² + (4/3)² + (5/3)²)/2
    // = 7/3, so t = (5/3)/√(7/9) and t² = 25/7. With the contrast (1, −1)/√2 the scores are
    // −d/√2: SS = 3·(5/3)²/2 = 25/6, SS_error = (42/9)/2 = 7/3, F = (25/6)/((7/3)/2) = 25/7.
    let d = one_way(2, &[vec![1.0, 3.0], vec![2.0, 5.0], vec![4.0, 4.0]]);
    let e = &effect_tests(&d, MauchlyApproximation::SecondOrder)[0];
    assert_close(e.ss, 25.0 / 6.0, 1e-14, "SS");
    assert_close(e.ss_error, 7.0 / 3.0, 1e-14, "SS_error");
    assert_eq!((e.df1, e.df2), (1, 2));
    assert_close(e.f, 25.0 / 7.0, 1e-14, "F");
    let pairs = pairwise_comparisons(&d, "A", 0.95).unwrap();
    let c = &pairs.comparisons[0];
    assert_close(c.t * c.t, e.f, 1e-13, "t² = F");
    assert!(c.t < 0.0, "level 1 − level 2 is negative");
    assert_close(c.p_unadjusted, e.p, 1e-12, "paired t p = F p");
    assert_eq!(pairs.family_size, 1);
    assert_close(c.p_bonferroni, c.p_unadjusted, 0.0, "one comparison: no correction");
}

#[test]
fn one_way_sums_of_squares_by_hand() {
    // Level means 2, 3, 7; grand mean 4: SS_A = 4·((−2)² + (−1)² + 3²) = 56.
    // Subject means 3, 4, 5, 4: SS_subjects = 3·(1 + 0 + 1 + 0) = 6.
    // SS_total = Σ(y − 4)² = 17 + 8 + 27 + 14 = 66, so SS_error = 66 − 56 − 6 = 4.
    // F = (56/2)/(4/6) = 42 on (2, 6) df; partial η² = 56/60.
    let d = one_way(3, &[vec![1.0, 2.0, 6.0], vec![2.0, 4.0, 6.0], vec![3.0, 3.0, 9.0], vec![2.0, 3.0, 7.0]]);
    let r = rm_anova(&d, &RmAnovaOptions::default()).unwrap();
    let e = r.effect("A").unwrap();
    assert_close(e.ss, 56.0, 1e-14, "SS");
    assert_close(e.ss_error, 4.0, 1e-13, "SS_error");
    assert_eq!((e.df1, e.df2), (2, 6));
    assert_close(e.f, 42.0, 1e-13, "F");
    assert_close(e.partial_eta_squared, 56.0 / 60.0, 1e-14, "partial η²");
    let means: Vec<f64> = r.means("A").unwrap().cells.iter().map(|c| c.mean).collect();
    assert_eq!(means.len(), 3);
    for (m, expected) in means.iter().zip([2.0, 3.0, 7.0]) {
        assert_close(*m, expected, 1e-15, "marginal mean");
    }
    // Level 1 per subject: 1, 2, 3, 2 → SD √(2/3), SE √(2/3)/2.
    let level1 = &r.means("A").unwrap().cells[0];
    assert_close(level1.standard_error, (2.0f64 / 3.0).sqrt() / 2.0, 1e-14, "SE");
    let t = 3.182_446_305_283_708; // t(0.975, 3), mpmath
    assert_close(level1.ci_upper - level1.mean, t * level1.standard_error, 1e-9, "CI half width");
    assert_eq!(r.pairwise[0].family, "pairwise comparisons of levels of `A`, 3 comparisons, Bonferroni");
}

#[test]
fn sums_of_squares_partition_the_total() {
    let mut rng = Xorshift(7);
    let d = rng.design(&[2, 3, 4], 6);
    let y = d.data();
    let grand = y.mean();
    let total: f64 = y.iter().map(|v| (v - grand).powi(2)).sum();
    let subjects: f64 = y.row_iter().map(|r| (r.mean() - grand).powi(2)).sum::<f64>() * d.n_cells() as f64;
    let effects = effect_tests(&d, MauchlyApproximation::SecondOrder);
    assert_eq!(effects.len(), 7);
    let explained: f64 = effects.iter().map(|e| e.ss + e.ss_error).sum();
    assert_close(explained + subjects, total, 1e-12, "SS partition");
    assert_eq!(effects.iter().map(|e| e.df1).sum::<usize>(), d.n_cells() - 1);
}

#[test]
fn epsilons_stay_in_range_and_order_the_p_values() {
    let mut rng = Xorshift(42);
    for (counts, n) in [(vec![4], 5), (vec![3, 4], 8), (vec![2, 3, 4], 12), (vec![5], 4), (vec![3, 3], 30)] {
        let d = rng.design(&counts, n);
        for e in effect_tests(&d, MauchlyApproximation::SecondOrder) {
            let lowest = 1.0 / e.df1 as f64;
            for (name, eps) in
                [("GG", e.greenhouse_geisser.epsilon), ("HF", e.huynh_feldt.epsilon), ("LB", e.lower_bound.epsilon)]
            {
                assert!((lowest..=1.0).contains(&eps), "{} {name} ε = {eps} outside [{lowest}, 1]", e.effect);
            }
            assert!(e.huynh_feldt.epsilon >= e.greenhouse_geisser.epsilon - 1e-15, "{}: HF ≥ GG", e.effect);
            let tol = 1e-12;
            assert!(e.p <= e.huynh_feldt.p + tol, "{}", e.effect);
            assert!(e.huynh_feldt.p <= e.greenhouse_geisser.p + tol, "{}", e.effect);
            assert!(e.greenhouse_geisser.p <= e.lower_bound.p + tol, "{}", e.effect);
            if let (Some(p1), Some(p2)) = (e.mauchly.p_first_order, e.mauchly.p_second_order) {
                assert!(p1 <= p2 && p2 <= 1.0, "{}: second-order correction raises p", e.effect);
                if e.df1 == 2 {
                    assert_close(p1, p2, 1e-15, "ω₂ = 0 for p = 2");
                }
            }
        }
    }
}

#[test]
fn tests_are_invariant_to_a_constant_per_subject() {
    let mut rng = Xorshift(3);
    let d = rng.design(&[3, 4], 9);
    let mut shifted = d.data().clone();
    for (i, mut row) in shifted.row_iter_mut().enumerate() {
        row.add_scalar_mut(100.0 * (i as f64 - 4.0));
    }
    let shifted = RmDesign::new(d.factors().to_vec(), d.subjects().to_vec(), shifted).unwrap();
    let a = effect_tests(&d, MauchlyApproximation::SecondOrder);
    let b = effect_tests(&shifted, MauchlyApproximation::SecondOrder);
    for (x, y) in a.iter().zip(&b) {
        assert_close(x.f, y.f, 1e-9, "F");
        assert_close(x.p, y.p, 1e-9, "p");
        assert_close(x.ss, y.ss, 1e-9, "SS");
        assert_close(x.greenhouse_geisser.epsilon, y.greenhouse_geisser.epsilon, 1e-9, "GG ε");
        assert_close(x.mauchly.w.unwrap(), y.mauchly.w.unwrap(), 1e-9, "W");
    }
}

#[test]
fn permuting_subjects_changes_nothing() {
    let mut rng = Xorshift(11);
    let d = rng.design(&[2, 3, 2], 7);
    let order = [3, 0, 6, 2, 5, 1, 4];
    let permuted = DMatrix::from_fn(7, d.n_cells(), |i, j| d.data()[(order[i], j)]);
    let labels = order.iter().map(|&i| d.subjects()[i].clone()).collect();
    let p = RmDesign::new(d.factors().to_vec(), labels, permuted).unwrap();
    let options = RmAnovaOptions::default();
    let (a, b) = (rm_anova(&d, &options).unwrap(), rm_anova(&p, &options).unwrap());
    for (x, y) in a.effects.iter().zip(&b.effects) {
        for (u, v, what) in [
            (x.ss, y.ss, "SS"),
            (x.ss_error, y.ss_error, "SS_error"),
            (x.f, y.f, "F"),
            (x.p, y.p, "p"),
            (x.greenhouse_geisser.epsilon, y.greenhouse_geisser.epsilon, "GG"),
            (x.huynh_feldt.p, y.huynh_feldt.p, "HF p"),
            (x.mauchly.w.unwrap(), y.mauchly.w.unwrap(), "W"),
        ] {
            assert_close(u, v, 1e-12, what);
        }
    }
    for (x, y) in a.marginal_means.iter().zip(&b.marginal_means) {
        for (c, e) in x.cells.iter().zip(&y.cells) {
            assert_close(c.mean, e.mean, 1e-12, "EMM");
            assert_close(c.ci_lower, e.ci_lower, 1e-12, "CI");
        }
    }
}

#[test]
fn a_two_level_factor_is_spherical_by_definition() {
    let mut rng = Xorshift(5);
    let d = rng.design(&[2, 3], 6);
    let r = rm_anova(&d, &RmAnovaOptions::default()).unwrap();
    let e = r.effect("F0").unwrap();
    assert_eq!(e.df1, 1);
    assert_eq!(e.mauchly.w, Some(1.0));
    assert!(!e.mauchly.applicable && e.mauchly.p.is_none() && e.mauchly.chi_square.is_none());
    for c in [&e.greenhouse_geisser, &e.huynh_feldt, &e.lower_bound] {
        assert_eq!(c.epsilon, 1.0);
        assert_eq!(c.p, e.p);
    }
    // …and its F is the squared paired t of the subjects' marginal means.
    let t = r.pairwise[0].comparisons[0].t;
    assert_close(t * t, e.f, 1e-12, "t² = F");
}

#[test]
fn compound_symmetric_data_give_epsilon_one() {
    // Contrast scores ±(√3)·e_k for k = 1..3, each pair of subjects sharing a subject effect:
    // the scores are centred with covariance exactly proportional to the identity and
    // uncorrelated with the subject effects, so the cell covariance is a·I + b·J.
    let basis = DMatrix::from_row_slice(
        4,
        3,
        &[0.5f64.sqrt(), 0.0, 0.5, -(0.5f64.sqrt()), 0.0, 0.5, 0.0, 0.5f64.sqrt(), -0.5, 0.0, -(0.5f64.sqrt()), -0.5],
    );
    let level_means = [10.0, 12.0, 11.0, 15.0];
    let subject_effects = [-3.0, 1.0, 4.0];
    let mut rows = Vec::new();
    for k in 0..3 {
        for sign in [1.0, -1.0] {
            let row: Vec<f64> =
                (0..4).map(|c| level_means[c] + subject_effects[k] + sign * 3f64.sqrt() * basis[(c, k)]).collect();
            rows.push(row);
        }
    }
    let d = one_way(4, &rows);
    let e = &effect_tests(&d, MauchlyApproximation::SecondOrder)[0];
    assert_close(e.greenhouse_geisser.epsilon, 1.0, 1e-14, "GG ε");
    assert_close(e.mauchly.w.unwrap(), 1.0, 1e-12, "W");
    assert!(e.huynh_feldt_epsilon_raw.unwrap() >= 1.0);
    assert_close(e.greenhouse_geisser.p, e.p, 1e-12, "GG p");
}

#[test]
fn too_few_subjects_for_mauchly() {
    // 3 subjects, 4 levels: S (3 × 3) has rank 2, so W = 0 and no χ² can be formed.
    let d = one_way(4, &[vec![1.0, 2.0, 4.0, 3.0], vec![2.0, 2.5, 5.0, 3.0], vec![0.0, 3.0, 3.5, 4.0]]);
    let e = &effect_tests(&d, MauchlyApproximation::SecondOrder)[0];
    assert_eq!(e.mauchly.w, Some(0.0));
    assert!(e.mauchly.applicable && e.mauchly.chi_square.is_none() && e.mauchly.p.is_none());
    // Rank 2 bounds ε̂ by 2/3, so n − 1 − p·ε̂ ≥ 0 and Huynh–Feldt is still defined here.
    assert!(e.greenhouse_geisser.epsilon <= 2.0 / 3.0 + 1e-15);
    assert!((1.0 / 3.0..=1.0).contains(&e.huynh_feldt.epsilon));
    // 2 subjects, 3 levels: ε̂ ≥ 1/2 makes n − 1 − p·ε̂ = 1 − 2ε̂ ≤ 0; Huynh–Feldt's formula
    // is undefined and its capped ε is taken as 1.
    let d = one_way(3, &[vec![1.0, 2.0, 4.0], vec![2.0, 2.5, 5.5]]);
    let e = &effect_tests(&d, MauchlyApproximation::SecondOrder)[0];
    assert_eq!(e.huynh_feldt_epsilon_raw, None);
    assert_eq!(e.huynh_feldt.epsilon, 1.0);
    assert_eq!(e.mauchly.w, Some(0.0));
}

#[test]
fn simple_comparisons_form_one_family_per_level() {
    let mut rng = Xorshift(9);
    let d = rng.design(&[3, 2], 8);
    let families = simple_pairwise_comparisons(&d, "F0", "F1", 0.95).unwrap();
    assert_eq!(families.len(), 2);
    for (f, level) in families.iter().zip(["1", "2"]) {
        assert_eq!(f.family_size, 3);
        assert_eq!(f.within.as_ref().unwrap().level, level);
        assert!(f.family.contains("at F1 = ") && f.family.ends_with("3 comparisons, Bonferroni"));
        for c in &f.comparisons {
            assert_close(c.p_bonferroni, (c.p_unadjusted * 3.0).min(1.0), 1e-15, "Bonferroni");
            assert!(c.ci_lower <= c.mean_difference && c.mean_difference <= c.ci_upper);
        }
    }
    // At F1 = 1 the comparison of F0 levels 1 and 2 is a paired t test on those two cells.
    let cell = |s: usize, a: usize, b: usize| d.data()[(s, a * 2 + b)];
    let diffs: Vec<f64> = (0..8).map(|s| cell(s, 0, 0) - cell(s, 1, 0)).collect();
    let mean = diffs.iter().sum::<f64>() / 8.0;
    assert_close(families[0].comparisons[0].mean_difference, mean, 1e-13, "simple difference");
    assert!(matches!(simple_pairwise_comparisons(&d, "F0", "F0", 0.95), Err(StatsError::SameFactor { .. })));
    assert!(matches!(pairwise_comparisons(&d, "nope", 0.95), Err(StatsError::UnknownFactor { .. })));
}

#[test]
fn the_report_has_every_table() {
    let mut rng = Xorshift(1);
    let d = rng.design(&[2, 3], 5);
    let options = RmAnovaOptions { notes: vec![SINGLE_TRIAL_SUBJECTS_NOTE.to_string()], ..Default::default() };
    let text = rm_anova(&d, &options).unwrap().to_text();
    for needle in [
        "Mauchly's test of sphericity",
        "Tests of within-subjects effects",
        "Greenhouse-Geisser",
        "Huynh-Feldt",
        "Lower bound",
        "Error(F0:F1)",
        "Estimated marginal means: F0:F1",
        "Pairwise comparisons: F1",
        "Pairwise comparisons: F1 at F0 = 2",
        "not independent samples",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
}
