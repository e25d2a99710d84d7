pub fn run_eval(_args: &[String]) -> anyhow::Result<()> { anyhow::bail!("not built yet") }
pub fn run_eval_depth(_args: &[String]) -> anyhow::Result<()> { anyhow::bail!("not built yet") }
