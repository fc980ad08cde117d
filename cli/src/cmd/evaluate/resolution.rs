use super::{Ctx, SectionOut};

pub fn run(_ctx: &Ctx) -> anyhow::Result<SectionOut> {
    anyhow::bail!("section not built yet")
}
