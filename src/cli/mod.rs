//! One module per subcommand; each exposes its clap `Args` and `run`.

pub mod anova;
pub mod bench;
pub mod calibrate;
pub mod serve;
pub mod simulate;
pub mod study_flags;
pub mod tune;
pub mod validate;
pub mod worker;
