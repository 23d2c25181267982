//! `--timings`: where one command's wall clock went, step by step, for
//! `trace`, `xray`, `shotline` and `inside`.

/// Wall-clock ms of each step of one `trace`, in order.
#[derive(Default)]
pub struct Timings(Vec<(&'static str, f64)>);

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
        self.push("pipeline creation", pipeline_ms);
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
        self.push("own BVH build", b.own_bvh_ms);
        self.push(
            "tracer, other",
            (tracer_ms - b.order_ms - b.accel.build_ms - b.own_bvh_ms).max(0.0),
        );
    }

    pub fn push(&mut self, step: &'static str, ms: f64) {
        self.0.push((step, ms));
    }

    pub fn since(&mut self, step: &'static str, t: std::time::Instant) {
        self.push(step, t.elapsed().as_secs_f64() * 1e3);
    }

    pub fn json(&self) -> serde_json::Value {
        serde_json::Value::Object(
            self.0
                .iter()
                .map(|(k, v)| (k.to_string(), serde_json::json!((v * 1e3).round() / 1e3)))
                .collect(),
        )
    }

    pub fn print(&self) {
        eprintln!("timings (ms):");
        for (k, v) in &self.0 {
            eprintln!("  {k:<24} {v:>10.1}");
        }
    }
}
