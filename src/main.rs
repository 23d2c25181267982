use multihit::*;
fn main() -> anyhow::Result<()> {
    let ctx = Context::new(&ContextOptions { validation: Some(true), device: None })?;
    println!("{:#?}", ctx.info());
    let scene = Scene::load(&std::env::args().nth(1).unwrap_or("builtin:shells".into()))?;
    let t = std::time::Instant::now();
    let tracer = Tracer::new(&ctx, &scene)?;
    println!("build {:?} {:?}", t.elapsed(), tracer.build_stats());
    let rays = Rays::camera(&scene.camera, 64, 64)?;
    for q in [Query::first_hit(), Query::default(), Query { sort: SortMode::PostPass, layout: HitLayout::Soa, ..Query::default() }, Query::closest(4)] {
        let t = std::time::Instant::now();
        let h = tracer.trace(&rays, &q)?;
        println!("{} {:?} hits {} ray2080 {:?}", q.label(), t.elapsed(), h.hits.len(), &h.ray(2080)[..h.ray(2080).len().min(4)]);
    }
    for m in ctx.take_validation_messages() { println!("VALIDATION {m}"); }
    Ok(())
}
