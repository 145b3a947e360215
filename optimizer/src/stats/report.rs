//! A plain-text report of an [`RmAnova`] laid out like SPSS's GLM repeated-measures output:
//! Mauchly's test, tests of within-subjects effects (sphericity assumed, Greenhouse–Geisser,
//! Huynh–Feldt, lower bound), estimated marginal means, pairwise comparisons.

use std::fmt::Write;

use super::analysis::RmAnova;
use super::marginal::PairwiseFamily;
use super::rm_anova::{CorrectedTest, MauchlyApproximation};

/// A text table: the first `label_columns` columns are left-aligned, the rest right-aligned.
struct Table {
    title: String,
    header: Vec<String>,
    label_columns: usize,
    rows: Vec<Vec<String>>,
    footnotes: Vec<String>,
}

impl Table {
    fn new(title: impl Into<String>, header: &[&str], label_columns: usize) -> Self {
        Self {
            title: title.into(),
            header: header.iter().map(|h| h.to_string()).collect(),
            label_columns,
            rows: Vec::new(),
            footnotes: Vec::new(),
        }
    }

    fn render(&self, out: &mut String) {
        let width = |s: &str| s.chars().count();
        let mut widths: Vec<usize> = self.header.iter().map(|h| width(h)).collect();
        for row in &self.rows {
            for (w, cell) in widths.iter_mut().zip(row) {
                *w = (*w).max(width(cell));
            }
        }
        let line = |cells: &[String]| -> String {
            let parts: Vec<String> = cells
                .iter()
                .zip(&widths)
                .enumerate()
                .map(|(i, (c, &w))| {
                    let pad = " ".repeat(w - width(c));
                    if i < self.label_columns { format!("{c}{pad}") } else { format!("{pad}{c}") }
                })
                .collect();
            parts.join("  ").trim_end().to_string()
        };
        let total: usize = widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1);
        let _ = writeln!(out, "{}", self.title);
        let _ = writeln!(out, "{}", "=".repeat(total.max(width(&self.title))));
        let _ = writeln!(out, "{}", line(&self.header));
        let _ = writeln!(out, "{}", "-".repeat(total));
        for row in &self.rows {
            let _ = writeln!(out, "{}", line(row));
        }
        for note in &self.footnotes {
            let _ = writeln!(out, "  {note}");
        }
        out.push('\n');
    }
}

/// A statistic with four decimals, or in scientific notation when very large or small.
fn num(x: f64) -> String {
    if !x.is_finite() {
        return if x.is_nan() { "n/a".into() } else { "inf".into() };
    }
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e7).contains(&a) { format!("{x:.4e}") } else { format!("{x:.4}") }
}

/// A p-value with four decimals, "< 0.0001" below that.
fn pval(p: f64) -> String {
    if p.is_nan() {
        "n/a".into()
    } else if p < 1e-4 {
        "< 0.0001".into()
    } else {
        format!("{p:.4}")
    }
}

fn df(x: f64) -> String {
    if (x - x.round()).abs() < 1e-12 { format!("{}", x.round()) } else { format!("{x:.3}") }
}

/// The SPSS-like report of the whole analysis.
pub fn text_report(result: &RmAnova) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "Repeated-measures ANOVA, all factors within subjects");
    let _ = writeln!(out, "Subjects: {}", result.n_subjects);
    for f in &result.factors {
        let _ = writeln!(out, "Factor {}: {} levels ({})", f.name, f.levels.len(), f.levels.join(", "));
    }
    for note in &result.notes {
        let _ = writeln!(out, "Note: {note}");
    }
    out.push('\n');

    let approximation = match result.mauchly_approximation {
        MauchlyApproximation::SecondOrder => "chi-square with the second-order correction, as R's mauchly.test",
        MauchlyApproximation::FirstOrder => "plain chi-square approximation",
    };
    let mut mauchly = Table::new(
        "Mauchly's test of sphericity",
        &["Effect", "Mauchly's W", "Approx. chi2", "df", "Sig.", "eps GG", "eps HF", "eps lower"],
        1,
    );
    for e in &result.effects {
        let m = &e.mauchly;
        mauchly.rows.push(vec![
            e.effect.clone(),
            m.w.map_or("n/a".into(), num),
            m.chi_square.map_or(if m.applicable { "n/a".into() } else { String::new() }, num),
            m.df.to_string(),
            m.p.map_or(String::new(), pval),
            num(e.greenhouse_geisser.epsilon),
            num(e.huynh_feldt.epsilon),
            num(e.lower_bound.epsilon),
        ]);
    }
    mauchly.footnotes.push(format!("Sig.: {approximation}."));
    mauchly.footnotes.push("Effects with df 1 are spherical by definition (W = 1, every epsilon 1).".into());
    if result.effects.iter().any(|e| e.huynh_feldt_epsilon_raw.is_some_and(|r| r > 1.0)) {
        mauchly.footnotes.push("eps HF is capped at 1; the uncapped values are in the JSON output.".into());
    }
    mauchly.render(&mut out);

    let mut tests = Table::new(
        "Tests of within-subjects effects",
        &["Source", "Correction", "Sum of squares", "df", "Mean square", "F", "Sig.", "Partial eta2"],
        2,
    );
    let corrections = |e: &super::rm_anova::EffectTest| -> [(&'static str, CorrectedTest); 4] {
        let assumed = CorrectedTest {
            epsilon: 1.0,
            df1: e.df1 as f64,
            df2: e.df2 as f64,
            ms: e.ms,
            ms_error: e.ms_error,
            p: e.p,
        };
        [
            ("Sphericity assumed", assumed),
            ("Greenhouse-Geisser", e.greenhouse_geisser.clone()),
            ("Huynh-Feldt", e.huynh_feldt.clone()),
            ("Lower bound", e.lower_bound.clone()),
        ]
    };
    for e in &result.effects {
        for (i, (label, c)) in corrections(e).iter().enumerate() {
            tests.rows.push(vec![
                if i == 0 { e.effect.clone() } else { String::new() },
                label.to_string(),
                num(e.ss),
                df(c.df1),
                num(c.ms),
                num(e.f),
                pval(c.p),
                num(e.partial_eta_squared),
            ]);
        }
        for (i, (label, c)) in corrections(e).iter().enumerate() {
            tests.rows.push(vec![
                if i == 0 { format!("Error({})", e.effect) } else { String::new() },
                label.to_string(),
                num(e.ss_error),
                df(c.df2),
                num(c.ms_error),
                String::new(),
                String::new(),
                String::new(),
            ]);
        }
    }
    tests.render(&mut out);

    let percent = format!("{}%", result.confidence_level * 100.0);
    for means in &result.marginal_means {
        let mut header: Vec<&str> = means.factors.iter().map(String::as_str).collect();
        let lower = format!("{percent} CI lower");
        let upper = format!("{percent} CI upper");
        header.extend(["Mean", "Std. error", lower.as_str(), upper.as_str()]);
        let mut table = Table::new(format!("Estimated marginal means: {}", means.effect), &header, means.factors.len());
        for c in &means.cells {
            let mut row = c.levels.clone();
            row.extend([num(c.mean), num(c.standard_error), num(c.ci_lower), num(c.ci_upper)]);
            table.rows.push(row);
        }
        table.footnotes.push(format!("Intervals use t with {} df.", means.df));
        table.render(&mut out);
    }

    for family in result.pairwise.iter().chain(&result.simple_pairwise) {
        pairwise_table(family, &percent).render(&mut out);
    }
    out
}

fn pairwise_table(family: &PairwiseFamily, percent: &str) -> Table {
    let title = match &family.within {
        None => format!("Pairwise comparisons: {}", family.factor),
        Some(w) => format!("Pairwise comparisons: {} at {} = {}", family.factor, w.factor, w.level),
    };
    let lower = format!("{percent} CI lower");
    let upper = format!("{percent} CI upper");
    let mut table = Table::new(
        title,
        &["(I)", "(J)", "Mean diff. (I-J)", "Std. error", "t", "df", "Sig.", lower.as_str(), upper.as_str()],
        2,
    );
    for c in &family.comparisons {
        table.rows.push(vec![
            c.level_i.clone(),
            c.level_j.clone(),
            num(c.mean_difference),
            num(c.standard_error),
            num(c.t),
            c.df.to_string(),
            pval(c.p_bonferroni),
            num(c.ci_lower),
            num(c.ci_upper),
        ]);
    }
    table.footnotes.push(format!("Family: {}; Sig. and intervals are adjusted.", family.family));
    table
}
