//! The repeated-measures ANOVA against published results (../shared/testdata/rm-anova).
//!
//! Every effect of every case is compared with `reference_impl` (an implementation checked
//! against statsmodels, spm1d and pingouin) to 1e-9 relative, and with `expected_upstream`
//! (the numbers as their source printed them) to the precision printed: a value given with d
//! decimals must equal ours rounded to d decimals.
//!
//! Two sources do not round, and the test says exactly where instead of loosening the
//! tolerance everywhere:
//! - Abdi (2010) truncates some values: p_GG 0.05999 is printed 0.059, the lower-bound p
//!   0.0816 as 0.081, and the Huynh–Feldt df₂ 7.046 as 7.04 (12 × ε̃ with ε̃ first rounded to
//!   0.587 gives 7.044, which rounds to 7.04). His F (5.357 → 5.36) and GG df₁ (1.338 → 1.34)
//!   are rounded. The test requires those three to be truncations and the rest roundings.
//! - Field's "I'm a celebrity" case lists p_GG as 0.059 (`pGG_as_listed`). That value cannot
//!   come from the F and df printed beside it: F = 3.794 on the listed (1.599, 11.19) df gives
//!   p = 0.0626, and the exact p is 0.06258 (which SPSS would print as .063). The listed 0.059
//!   is identical to the Abdi case's p_GG, defined just before it in spm1d's data file, so it
//!   is most likely carried over from there. The test checks our value against the one the
//!   listed df imply and asserts that the listed 0.059 is not what the data give.
//! - pingouin reports Mauchly's p as 1 for a two-level factor, where no test exists; we report
//!   none (SPSS leaves Sig. blank), and the test accepts pingouin's 1 only for such effects.

use std::collections::BTreeMap;
use std::path::PathBuf;

use optimizer::stats::{EffectTest, Factor, LongRow, RmAnova, RmAnovaOptions, RmDesign, rm_anova};
use serde_json::Value;

const RELATIVE_TOLERANCE: f64 = 1e-9;

fn golden_path() -> PathBuf {
    // The repository root is the parent of this crate; the shared data sit beside the
    // repository (/work/main and /work/shared, or a worktree such as /work/wt-stats).
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/testdata/rm-anova/golden.json"))
}

fn load_golden() -> Option<BTreeMap<String, Value>> {
    let path = golden_path();
    match std::fs::read_to_string(&path) {
        Ok(text) => Some(serde_json::from_str(&text).expect("golden.json is valid JSON")),
        Err(_) => {
            eprintln!("skipping: ../shared/testdata not present ({} not found)", path.display());
            None
        }
    }
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

/// Build a case's design: level labels are numbers except where the case names them.
fn case_design(name: &str, case: &Value) -> RmDesign {
    let levels: Vec<usize> = numbers(&case["levels"]).iter().map(|&l| l as usize).collect();
    let names: Vec<String> = match case.get("factors") {
        Some(f) => f.as_array().unwrap().iter().map(|n| n.as_str().unwrap().to_string()).collect(),
        None => {
            assert_eq!(levels.len(), 1, "{name}: unnamed factors only for one-way cases");
            vec!["A".to_string()]
        }
    };
    let order = case.get("column_order").and_then(Value::as_str).unwrap_or("C-order");
    let factors: Vec<Factor> = if order.starts_with("C-order") {
        names.iter().zip(&levels).map(|(n, &l)| Factor::numbered(n.clone(), l)).collect()
    } else if order.starts_with("pandas sorted labels") {
        // pingouin's wide layout: still C order, but with each factor's labels sorted.
        assert!(order.contains("Time(Post,Pre)") && order.contains("Metric(Action,Client,Product)"), "{order}");
        vec![Factor::new("Time", ["Post", "Pre"]), Factor::new("Metric", ["Action", "Client", "Product"])]
    } else {
        panic!("{name}: unknown column_order {order:?}");
    };
    let wide: Vec<Vec<f64>> = case["wide"].as_array().unwrap().iter().map(numbers).collect();
    RmDesign::from_wide(factors, &wide).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Comparisons of one case, collecting every mismatch rather than stopping at the first.
#[derive(Default)]
struct Checker {
    failures: Vec<String>,
    max_relative_deviation: f64,
    compared: usize,
}

impl Checker {
    fn reference(&mut self, what: &str, ours: f64, reference: f64) {
        self.compared += 1;
        let deviation = if ours == reference { 0.0 } else { (ours - reference).abs() / reference.abs().max(1e-300) };
        self.max_relative_deviation = self.max_relative_deviation.max(deviation);
        if deviation.is_nan() || deviation > RELATIVE_TOLERANCE {
            self.failures.push(format!("{what}: ours {ours:e}, reference {reference:e} (relative {deviation:.2e})"));
        }
    }

    fn fail(&mut self, message: String) {
        self.failures.push(message);
    }

    /// `published` printed with d decimals must be ours rounded (or, with `truncated`,
    /// truncated) to d decimals.
    fn published(&mut self, what: &str, ours: f64, published: f64, truncated: bool) {
        self.compared += 1;
        let d = decimals(published);
        let unit = 10f64.powi(-(d as i32));
        let slack = 1e-9 * unit;
        let ok = if truncated {
            ours >= published - slack && ours < published + unit + slack && (ours - published).abs() > 0.5 * unit
        } else {
            (ours - published).abs() <= 0.5 * unit + slack
        };
        if !ok {
            let how = if truncated { "truncated" } else { "rounded" };
            self.fail(format!("{what}: ours {ours}, published {published} ({d} decimals, {how})"));
        }
    }
}

/// The number of decimals a published value was given with (its shortest representation).
fn decimals(x: f64) -> usize {
    let text = format!("{x}");
    text.split_once('.').map_or(0, |(_, fraction)| fraction.len())
}

fn optional(v: &Value) -> Option<f64> {
    v.as_f64()
}

/// Compare one effect with its `reference_impl` entry.
fn check_reference(check: &mut Checker, case: &str, ours: &EffectTest, reference: &Value) {
    let what = |field: &str| format!("{case} {} {field}", ours.effect);
    let scalar = |field: &str| reference[field].as_f64().unwrap_or_else(|| panic!("{case}: {field} missing"));
    for (field, value) in [
        ("SS", ours.ss),
        ("df1", ours.df1 as f64),
        ("SS_err", ours.ss_error),
        ("df2", ours.df2 as f64),
        ("F", ours.f),
        ("p", ours.p),
        ("np2", ours.partial_eta_squared),
    ] {
        check.reference(&what(field), value, scalar(field));
    }

    if ours.df1 == 1 {
        // Not applicable upstream (null); spherical by definition here.
        for field in ["eps_GG", "eps_HF", "eps_HF_raw", "eps_LB", "p_GG", "p_HF", "W", "chi2", "p_mauchly_R"] {
            if !reference[field].is_null() {
                check.fail(format!("{} expected null for a 1-df effect", what(field)));
            }
        }
        let spherical = [&ours.greenhouse_geisser, &ours.huynh_feldt, &ours.lower_bound]
            .iter()
            .all(|c| c.epsilon == 1.0 && c.p == ours.p);
        let m = &ours.mauchly;
        if !spherical || m.w != Some(1.0) || m.applicable || m.p.is_some() || m.chi_square.is_some() {
            check.fail(format!("{}: a 1-df effect must give W = 1, every ε = 1, no Mauchly p", what("sphericity")));
        }
        if ours.huynh_feldt_epsilon_raw != Some(1.0) {
            check.fail(format!(
                "{}: raw HF ε of a 1-df effect is {:?}",
                what("eps_HF_raw"),
                ours.huynh_feldt_epsilon_raw
            ));
        }
        return;
    }

    let m = &ours.mauchly;
    let pairs = [
        ("eps_GG", Some(ours.greenhouse_geisser.epsilon)),
        ("eps_HF", Some(ours.huynh_feldt.epsilon)),
        ("eps_HF_raw", ours.huynh_feldt_epsilon_raw),
        ("eps_LB", Some(ours.lower_bound.epsilon)),
        ("p_GG", Some(ours.greenhouse_geisser.p)),
        ("p_HF", Some(ours.huynh_feldt.p)),
        ("W", m.w),
        ("chi2", m.chi_square),
        ("chi2_df", Some(m.df as f64)),
        ("p_mauchly_R", m.p_second_order),
        ("p_mauchly_1st", m.p_first_order),
    ];
    for (field, value) in pairs {
        match (value, optional(&reference[field])) {
            (Some(v), Some(r)) => check.reference(&what(field), v, r),
            (v, r) => check.fail(format!("{}: ours {v:?}, reference {r:?}", what(field))),
        }
    }
    if m.p != m.p_second_order {
        check.fail(format!("{}: the default Mauchly p must be the second-order one", what("p")));
    }
    check.reference(&what("GG df1"), ours.greenhouse_geisser.df1, ours.df1 as f64 * scalar("eps_GG"));
    check.reference(&what("HF df2"), ours.huynh_feldt.df2, ours.df2 as f64 * scalar("eps_HF"));
}

/// Values of the upstream key for one effect (one number, or a (df1, df2) pair).
fn upstream_quantity(key: &str, e: &EffectTest) -> Vec<Option<f64>> {
    match key {
        "F" => vec![Some(e.f)],
        "SS" => vec![Some(e.ss)],
        "SS_err" => vec![Some(e.ss_error)],
        "df1" => vec![Some(e.df1 as f64)],
        "df2" => vec![Some(e.df2 as f64)],
        "p" => vec![Some(e.p)],
        "np2" => vec![Some(e.partial_eta_squared)],
        "eps" => vec![Some(e.greenhouse_geisser.epsilon)],
        "W" => vec![e.mauchly.w],
        // pingouin prints 1 where no sphericity test exists (1-df effects); see the module doc.
        "p_spher" => vec![Some(e.mauchly.p.unwrap_or(1.0))],
        "df" => vec![Some(e.df1 as f64), Some(e.df2 as f64)],
        "dfGG" => vec![Some(e.greenhouse_geisser.df1), Some(e.greenhouse_geisser.df2)],
        "dfHF" => vec![Some(e.huynh_feldt.df1), Some(e.huynh_feldt.df2)],
        "pGG" => vec![Some(e.greenhouse_geisser.p)],
        "pHF" => vec![Some(e.huynh_feldt.p)],
        "p_lower_bound" => vec![Some(e.lower_bound.p)],
        other => panic!("unhandled upstream key {other:?}: decide how to compare it"),
    }
}

/// Which published values a source truncated rather than rounded: (case, key, position).
const TRUNCATED: &[(&str, &str, usize)] = &[
    ("abdi_2010_greenhouse_geisser", "pGG", 0),
    ("abdi_2010_greenhouse_geisser", "p_lower_bound", 0),
    ("abdi_2010_greenhouse_geisser", "dfHF", 1),
];

fn check_upstream(check: &mut Checker, case_name: &str, case: &Value, result: &RmAnova) {
    let upstream = case["expected_upstream"].as_object().unwrap();
    let order: Vec<String> = match upstream.get("order") {
        Some(o) => o.as_array().unwrap().iter().map(|n| n.as_str().unwrap().to_string()).collect(),
        None => vec![result.effects[0].effect.clone()],
    };
    assert_eq!(
        order,
        result.effects.iter().map(|e| e.effect.clone()).collect::<Vec<_>>(),
        "{case_name}: effects in the published order"
    );
    for (key, value) in upstream {
        if key == "order" {
            continue;
        }
        if key == "pGG_as_listed" {
            check_field_listed_p_gg(check, case_name, &result.effects[0], value.as_f64().unwrap(), upstream);
            continue;
        }
        // One entry per effect when `order` is given; a single effect's value otherwise.
        let per_effect: Vec<&Value> =
            if upstream.contains_key("order") { value.as_array().unwrap().iter().collect() } else { vec![value] };
        assert_eq!(per_effect.len(), order.len(), "{case_name} {key}");
        for (effect, published) in result.effects.iter().zip(per_effect) {
            let ours = upstream_quantity(key, effect);
            let published: Vec<Option<f64>> = match published {
                Value::Array(items) => items.iter().map(Value::as_f64).collect(),
                v => vec![v.as_f64()],
            };
            assert_eq!(ours.len(), published.len(), "{case_name} {key}");
            for (i, (o, p)) in ours.iter().zip(&published).enumerate() {
                let what = format!("{case_name} upstream {key}[{i}] of {}", effect.effect);
                match (o, p) {
                    (Some(o), Some(p)) => {
                        let truncated = TRUNCATED.contains(&(case_name, key.as_str(), i));
                        check.published(&what, *o, *p, truncated);
                    }
                    // Not published (pingouin's W of a two-level factor): nothing to compare.
                    (_, None) => {}
                    (None, Some(p)) => check.fail(format!("{what}: published {p}, ours none")),
                }
            }
        }
    }
}

/// Field's listed p_GG (see the module doc): check ours against what the listed F and GG df
/// imply, and that the listed value is not what the data give.
fn check_field_listed_p_gg(
    check: &mut Checker,
    case_name: &str,
    e: &EffectTest,
    listed: f64,
    upstream: &serde_json::Map<String, Value>,
) {
    use statrs::distribution::{ContinuousCDF, FisherSnedecor};
    let f = upstream["F"].as_f64().unwrap();
    let df = numbers(&upstream["dfGG"]);
    let implied = FisherSnedecor::new(df[0], df[1]).unwrap().sf(f);
    // The listed F and df are rounded, so what they imply agrees with ours to ~1e-4.
    if (e.greenhouse_geisser.p - implied).abs() > 1e-4 {
        check.fail(format!("{case_name}: p_GG {} vs {implied} implied by the listed F and df", e.greenhouse_geisser.p));
    }
    check.published(&format!("{case_name} p_GG (SPSS-style, 3 decimals)"), e.greenhouse_geisser.p, 0.063, false);
    if (e.greenhouse_geisser.p - listed).abs() <= 0.0005 {
        check.fail(format!("{case_name}: the listed p_GG {listed} was expected to disagree with the data"));
    }
}

fn run_case(name: &str, case: &Value) -> Checker {
    let design = case_design(name, case);
    let result = rm_anova(&design, &RmAnovaOptions::default()).unwrap();
    let mut check = Checker::default();
    let reference = case["reference_impl"].as_array().unwrap();
    assert_eq!(reference.len(), result.effects.len(), "{name}: every effect has a reference");
    for (ours, r) in result.effects.iter().zip(reference) {
        assert_eq!(ours.effect, r["effect"].as_str().unwrap(), "{name}: effect order");
        check_reference(&mut check, name, ours, r);
    }
    check_upstream(&mut check, name, case, &result);
    check
}

#[test]
fn golden_cases_match_reference_and_published_values() {
    let Some(golden) = load_golden() else { return };
    assert_eq!(golden.len(), 5, "the five documented cases");
    let mut failures = Vec::new();
    for (name, case) in &golden {
        let check = run_case(name, case);
        eprintln!(
            "{name}: {} comparisons, max relative deviation from reference_impl {:.2e}",
            check.compared, check.max_relative_deviation
        );
        failures.extend(check.failures);
    }
    assert!(failures.is_empty(), "{} mismatch(es):\n{}", failures.len(), failures.join("\n"));
}

/// pingouin's case given the long way round, with levels in their natural (first-appearance)
/// order instead of pandas' sorted one: the tests are unchanged and the marginal means follow
/// the new level order.
#[test]
fn pingouin_case_from_long_rows_in_natural_level_order() {
    let Some(golden) = load_golden() else { return };
    let case = &golden["pingouin_rm_anova2"];
    let sorted = case_design("pingouin_rm_anova2", case);
    let time = ["Pre", "Post"];
    let metric = ["Product", "Client", "Action"];
    let mut rows = Vec::new();
    for (s, subject) in sorted.subjects().iter().enumerate() {
        for t in time {
            for m in metric {
                let ti = sorted.factors()[0].levels.iter().position(|l| l == t).unwrap();
                let mi = sorted.factors()[1].levels.iter().position(|l| l == m).unwrap();
                rows.push(LongRow::new(format!("subject {subject}"), [t, m], sorted.data()[(s, ti * 3 + mi)]));
            }
        }
    }
    let natural = RmDesign::from_long(&["Time", "Metric"], &rows).unwrap();
    assert_eq!(natural.factors()[0].levels, time);
    assert_eq!(natural.factors()[1].levels, metric);
    let options = RmAnovaOptions::default();
    let (a, b) = (rm_anova(&sorted, &options).unwrap(), rm_anova(&natural, &options).unwrap());
    for (x, y) in a.effects.iter().zip(&b.effects) {
        for (u, v, what) in [
            (x.f, y.f, "F"),
            (x.p, y.p, "p"),
            (x.greenhouse_geisser.epsilon, y.greenhouse_geisser.epsilon, "GG ε"),
            (x.mauchly.w.unwrap(), y.mauchly.w.unwrap(), "W"),
        ] {
            assert!((u - v).abs() <= 1e-12 * u.abs().max(1.0), "{} {what}: {u} vs {v}", x.effect);
        }
    }
    let pre_sorted = &a.means("Time").unwrap().cells[1];
    let pre_natural = &b.means("Time").unwrap().cells[0];
    assert_eq!(
        (pre_sorted.levels.as_slice(), pre_natural.levels.as_slice()),
        (&["Pre".to_string()][..], &["Pre".to_string()][..])
    );
    assert!((pre_sorted.mean - pre_natural.mean).abs() < 1e-12);
}
