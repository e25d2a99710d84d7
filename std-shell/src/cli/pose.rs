pub fn run_pose2(_args: &[String]) -> anyhow::Result<()> { anyhow::bail!("not built yet") }
pub fn run_pnp(_args: &[String]) -> anyhow::Result<()> { anyhow::bail!("not built yet") }
