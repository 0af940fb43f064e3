//! `metrics.csv`: one row per evaluation, and what a caller sees of progress.

use std::fs;
use std::path::Path;

use anyhow::{bail, Context, Result};

use super::eval::Evaluation;
use crate::learners::UpdateStats;

/// One `metrics.csv` row.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MetricsRow {
    /// Environment steps.
    pub env_steps: u64,
    /// Updates.
    pub updates: u64,
    /// Wall time of the run so far, s.
    pub wall_s: f64,
    /// The evaluation.
    pub eval: Evaluation,
    /// Success rate of the iteration's collected (stochastic) episodes.
    pub train_success: f64,
    /// Mean of the update statistics since the previous row.
    pub stats: UpdateStats,
    /// Updates per second since the previous row.
    pub updates_per_s: f64,
}

/// The CSV header of `metrics.csv`.
pub const METRICS_HEADER: &str = "env_steps,updates,wall_s,success,success_unit_circle,final_error,train_success,\
critic_loss,actor_loss,alpha,log_prob,accuracy,i_nce,i_bo,i_club,updates_per_s";

impl MetricsRow {
    pub(crate) fn csv(&self) -> String {
        let s = &self.stats;
        format!(
            "{},{},{:.2},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.4},{:.4},{:.5},{:.5},{:.5},{:.1}",
            self.env_steps,
            self.updates,
            self.wall_s,
            self.eval.success,
            self.eval.success_unit_circle,
            self.eval.final_error,
            self.train_success,
            s.critic_loss,
            s.actor_loss,
            s.alpha,
            s.log_prob,
            s.accuracy,
            s.i_nce,
            s.i_bo,
            s.i_club,
            self.updates_per_s
        )
    }
}

/// Reads a run's `metrics.csv` into (header, rows of numbers).
pub fn read_metrics(dir: &Path) -> Result<Vec<Vec<f64>>> {
    let path = dir.join("metrics.csv");
    let text = fs::read_to_string(&path).with_context(|| format!("read {}", path.display()))?;
    parse_metrics(&text, &path)
}

pub(crate) fn parse_metrics(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h == METRICS_HEADER => {}
        _ => bail!("{} does not start with the metrics header", path.display()),
    }
    lines
        .enumerate()
        .map(|(i, l)| {
            l.split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<Vec<f64>, _>>()
                .with_context(|| format!("{} line {}", path.display(), i + 2))
        })
        .collect()
}

/// Column index of `name` in `metrics.csv`.
pub fn metrics_column(name: &str) -> Option<usize> {
    METRICS_HEADER.split(',').position(|c| c == name)
}

/// What the caller sees of progress.
pub trait Progress {
    /// After each iteration.
    fn iteration(&mut self, env_steps: u64, total: u64, updates_per_s: f64, stats: &UpdateStats);
    /// After each evaluation.
    fn evaluation(&mut self, row: &MetricsRow);
}

/// No output (tests).
pub struct Quiet;

impl Progress for Quiet {
    fn iteration(&mut self, _: u64, _: u64, _: f64, _: &UpdateStats) {}
    fn evaluation(&mut self, _: &MetricsRow) {}
}
