use std::process::ExitCode;

#[derive(clap::Args)]
pub struct TuneArgs {}

pub fn run(_args: TuneArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("kftune tune is not built yet")
}
