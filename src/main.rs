use multihit::*;
use multihit::reference::*;
fn main() -> anyhow::Result<()> {
    let ctx = Context::new(&ContextOptions { validation: Some(true), device: None })?;
    for name in multihit::scene::builtin_names() {
        let scene = Scene::load(&format!("builtin:{name}"))?;
        let tracer = Tracer::new(&ctx, &scene)?;
        let rays = if *name == "grid" { Rays::from_list(multihit::scene::grid_stress_rays())? } else { Rays::camera(&scene.camera, 128, 128)? };
        let t = std::time::Instant::now();
        let r = Reference::new(&scene);
        let refs = r.trace(&rays);
        println!("{name}: ref {:?} tris {}", t.elapsed(), scene.instance_triangle_count());
        for q in [Query::first_hit(), Query::default(), Query { sort: SortMode::PostPass, layout: HitLayout::Soa, ..Query::default() }, Query::closest(4), Query{sort: SortMode::None, ..Query::default()}] {
            let t = std::time::Instant::now();
            let h = tracer.trace(&rays, &q)?;
            let c = compare(&h, &refs, CompareOptions { merge: q.merge, sorted: q.sort != SortMode::None });
            println!("  {} {:?} hits {} exact {:.3}% missed {} extra {} order {} maxdt {:.2e} ovf {} ref {} opt {}", q.label(), t.elapsed(), h.hits.len(), c.exact_percent(), c.missed, c.extra, c.order_errors, c.max_dt, c.overflowed_rays, c.ref_crossings, c.optional_crossings);
            for e in c.examples.iter().take(2) { println!("    {e}"); }
        }
    }
    for m in ctx.take_validation_messages() { println!("VALIDATION {m}"); }
    Ok(())
}
