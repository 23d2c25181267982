//! The `multihit` command-line tool, on top of the `multihit` library: the
//! commands (`commands`), the benchmark (`bench`), and what a benchmark
//! leaves for people (`report`: tables, charts, heatmaps, X-ray PNGs).
//! A library too, so its tests can call the benchmark directly; the binary
//! is `src/main.rs`.

pub mod bench;
pub mod commands;
pub mod report;
