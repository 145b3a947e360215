use std::process::ExitCode;

#[derive(clap::Args)]
pub struct AnovaArgs {}

pub fn run(_args: AnovaArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("kftune anova is not built yet")
}
