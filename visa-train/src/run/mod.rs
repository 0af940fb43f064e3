//! Running the learners: a training run ([`train`]) with its collection ([`collect`]),
//! evaluation ([`eval`]), `metrics.csv` ([`metrics`]) and exact checkpoints ([`checkpoint`]);
//! export to the runtime's model file ([`export`]); fine-tuning on robot logs ([`finetune`]);
//! a policy served line by line to a peer in another language ([`act`]).

pub mod act;
pub mod checkpoint;
pub mod collect;
pub mod eval;
pub mod export;
pub mod finetune;
pub mod metrics;
pub mod paths;
pub mod robot_learn;
pub mod train;

pub use checkpoint::{write_atomic, Checkpoint, CHECKPOINT_FILE, CHECKPOINT_FORMAT, LEARNER_FILE};
pub use eval::{
    claw_angle, evaluate, evaluate_baseline, evaluate_episodes, evaluate_model, Baseline, DistanceBin, EpisodeOutcome,
    Evaluation,
};
pub use metrics::{metrics_column, read_metrics, MetricsRow, Progress, Quiet, METRICS_HEADER};
pub use train::{InitFrom, Plant, Run, TrainConfig, INIT_FROM_FILE};
