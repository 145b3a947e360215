//! `kftune anova`: repeated-measures ANOVA of a long-format CSV table (one row per
//! observation), printed as SPSS-like tables or, with `--json`, as the full result.

use std::path::PathBuf;
use std::process::ExitCode;

use optimizer::stats::{LongColumns, MauchlyApproximation, RmAnovaOptions, read_long_csv_path, rm_anova};

/// Which approximation gives Mauchly's p.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum MauchlyArg {
    /// The plain chi-square approximation.
    FirstOrder,
    /// With the second-order correction, as R's mauchly.test and SPSS (default).
    SecondOrder,
}

impl From<MauchlyArg> for MauchlyApproximation {
    fn from(arg: MauchlyArg) -> Self {
        match arg {
            MauchlyArg::FirstOrder => MauchlyApproximation::FirstOrder,
            MauchlyArg::SecondOrder => MauchlyApproximation::SecondOrder,
        }
    }
}

#[derive(clap::Args)]
pub struct AnovaArgs {
    /// The table: CSV with a header row, one row per subject and cell. Levels and subjects
    /// are ordered by first appearance.
    pub file: PathBuf,
    /// The column naming the subject.
    #[arg(long, value_name = "COL")]
    pub subject: String,
    /// A within-subjects factor column; repeat for several factors.
    #[arg(long = "factor", value_name = "COL", required = true)]
    pub factors: Vec<String>,
    /// The column holding the measured value.
    #[arg(long, value_name = "COL")]
    pub value: String,
    /// Print the whole result as JSON instead of tables.
    #[arg(long)]
    pub json: bool,
    /// The approximation reported as Mauchly's p (both are in the JSON).
    #[arg(long, value_enum, default_value_t = MauchlyArg::SecondOrder)]
    pub mauchly: MauchlyArg,
}

pub fn run(args: AnovaArgs) -> anyhow::Result<ExitCode> {
    let columns = LongColumns { subject: args.subject, factors: args.factors, value: args.value };
    let design = match read_long_csv_path(&args.file, &columns) {
        Ok(design) => design,
        Err(invalid) => {
            eprintln!("{}: {} problem(s)", args.file.display(), invalid.problems.len());
            for problem in &invalid.problems {
                eprintln!("{problem}");
            }
            return Ok(ExitCode::from(1));
        }
    };
    let options = RmAnovaOptions { mauchly: args.mauchly.into(), ..RmAnovaOptions::default() };
    let result = rm_anova(&design, &options)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        print!("{}", result.to_text());
    }
    Ok(ExitCode::SUCCESS)
}
