//! `--timings`: where one command's wall clock went, step by step, for
//! `trace`, `xray`, `shotline` and `inside`.

/// Wall-clock ms of each step of one `trace`, in order; a step that ran
/// beside others (on another thread) is marked so and does not add to
/// the wall clock.
#[derive(Default)]
pub struct Timings(Vec<(&'static str, f64, bool)>);

impl Timings {
    /// The trace's steps: the capacity sample (less its pipeline
    /// creation), pipeline creation (all of it; `trace_pipeline_ms` of it
    /// inside the trace's wall time, taken out of it), GPU time, readback
    /// and decode, the host's share of the trace's wall time, and writing
    /// (inside the streamed trace's wall time, taken out of it).
    pub fn add_trace(
        &mut self,
        sample_ms: f64,
        trace_pipeline_ms: f64,
        pipeline_ms: f64,
        gpu: &multihit::PassTimes,
        trace_wall: f64,
        write_ms: f64,
    ) {
        self.push("capacity sample", sample_ms);
        // vkCreate*Pipelines only: lavapipe compiles at the first launch,
        // so there the first trace (the sample, by default) carries it.
        // Those made during the tracer's build are there already.
        let before = self.get("pipeline creation").unwrap_or(0.0);
        match pipeline_ms - before {
            later if before == 0.0 => self.push("pipeline creation", later),
            later if later > 0.0 => self.push("pipeline creation, later", later),
            _ => {}
        }
        self.push("GPU trace", gpu.total_ms());
        self.push("readback + decode", gpu.readback_ms);
        self.push(
            "trace, other host",
            (trace_wall - trace_pipeline_ms - gpu.total_ms() - gpu.readback_ms - write_ms).max(0.0),
        );
        if write_ms > 0.0 {
            self.push("write", write_ms);
        }
    }

    /// The tracer's build: order, the driver's AS build, the own BVH and
    /// the rest of `Tracer::new`'s `tracer_ms`.
    pub fn tracer(&mut self, tracer: &multihit::Tracer, tracer_ms: f64) {
        let b = tracer.build_stats();
        self.push("build order", b.order_ms);
        self.push("AS build (driver)", b.accel.build_ms);
        if b.own_bvh_cached {
            self.push("own BVH load (cache)", b.own_bvh_ms);
        } else {
            self.push("own BVH build", b.own_bvh_ms);
        }
        self.push(
            "tracer, other",
            (tracer_ms - b.order_ms - b.accel.build_ms - b.own_bvh_ms).max(0.0),
        );
        // Made beside the own BVH's build (`Tracer::with_pipelines`).
        if tracer.pipeline_ms() > 0.0 {
            self.push_beside("pipeline creation", tracer.pipeline_ms());
        }
    }

    pub fn push(&mut self, step: &'static str, ms: f64) {
        self.0.push((step, ms, false));
    }

    /// A step that ran beside the ones before it.
    pub fn push_beside(&mut self, step: &'static str, ms: f64) {
        self.0.push((step, ms, true));
    }

    fn get(&self, step: &str) -> Option<f64> {
        self.0.iter().find(|s| s.0 == step).map(|s| s.1)
    }

    pub fn since(&mut self, step: &'static str, t: std::time::Instant) {
        self.push(step, t.elapsed().as_secs_f64() * 1e3);
    }

    /// Step -> ms, and `beside`: the steps that ran beside others (not
    /// part of the wall clock's sum).
    pub fn json(&self) -> serde_json::Value {
        let mut o: serde_json::Map<String, serde_json::Value> = self
            .0
            .iter()
            .map(|(k, v, _)| (k.to_string(), serde_json::json!((v * 1e3).round() / 1e3)))
            .collect();
        let beside: Vec<&str> = self.0.iter().filter(|s| s.2).map(|s| s.0).collect();
        o.insert("beside".into(), serde_json::json!(beside));
        serde_json::Value::Object(o)
    }

    pub fn print(&self) {
        eprintln!("timings (ms; \"beside\": on another thread, not in the sum):");
        for (k, v, beside) in &self.0 {
            let k = if *beside {
                format!("  {k} (beside)")
            } else {
                k.to_string()
            };
            eprintln!("  {k:<26} {v:>10.1}");
        }
        if let Some(mb) = peak_rss_mb() {
            eprintln!("peak RSS {mb:.1} MB");
        }
    }
}

/// This process's peak resident memory since it started or since
/// `/proc/self/clear_refs` was last written "5", MB (Linux `VmHWM`; None
/// elsewhere). A parent's `wait4` cannot tell a child's: Linux counts the
/// parent's memory at the fork in the child's peak.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = s
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}
