//! The run log: one MCAP file per run, written by a logger thread.
//!
//! The control tick only pushes fixed-size records into a lock-free single-producer queue
//! (`rtrb`), which never allocates and never blocks: when the queue is full a record is
//! dropped and counted. The logger thread turns records into JSON messages (JSON-schema
//! channels, which Foxglove plots directly) and finishes a chunk every second, so a killed
//! process loses at most the last second.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::contract::{JOINTS, STATE_DIM};

/// Topics.
pub const STATE_TOPIC: &str = "/dclaw/state";
/// Policy inputs and outputs.
pub const POLICY_TOPIC: &str = "/dclaw/policy";
/// Tick timing.
pub const TIMING_TOPIC: &str = "/dclaw/timing";
/// Episode start and end.
pub const EPISODE_TOPIC: &str = "/dclaw/episode";

/// The messages of the four topics, one type each: the writer serialises these, and the
/// channels' JSON schemas are generated from them ([`schemars`]), so the two cannot disagree.
mod messages {
    use schemars::JsonSchema;
    use serde::Serialize;

    use crate::contract::{JOINTS, STATE_DIM};

    /// `/dclaw/state`: what the bus read at one tick.
    #[derive(Serialize, JsonSchema)]
    pub(super) struct ClawState {
        pub episode: u32,
        pub step: u32,
        /// Joint angles, rad.
        pub joints: [f32; JOINTS],
        /// Joint velocities, rad/s.
        pub velocities: [f32; JOINTS],
        /// Joint currents, mA.
        pub currents_ma: [f32; JOINTS],
        /// Valve angle, rad (counts turns).
        pub valve: f32,
        /// Valve velocity, rad/s.
        pub valve_velocity: f32,
    }

    /// `/dclaw/policy`: the policy's input and output at one tick.
    #[derive(Serialize, JsonSchema)]
    pub(super) struct Policy {
        pub episode: u32,
        pub step: u32,
        /// The contract's state row.
        pub state: [f32; STATE_DIM],
        /// The action, in [−1, 1].
        pub action: [f32; JOINTS],
        /// The joint targets sent, rad.
        pub targets: [f32; JOINTS],
        /// Goal angle, rad.
        pub goal: f32,
        /// (cos, sin) of the goal.
        pub desired_goal: [f64; 2],
        /// (cos, sin) of the valve.
        pub achieved_goal: [f64; 2],
    }

    /// `/dclaw/timing`: one tick's timing.
    #[derive(Serialize, JsonSchema)]
    pub(super) struct Timing {
        pub read_us: f32,
        pub infer_us: f32,
        pub tick_us: f32,
        pub late_us: f32,
        pub overruns: u32,
    }

    /// `/dclaw/episode`: episode events, tagged by `event`.
    #[derive(Serialize, JsonSchema)]
    #[serde(tag = "event", rename_all = "lowercase")]
    pub(super) enum Episode {
        /// An episode started.
        Start { episode: u32, goal: f32, valve: f32 },
        /// A tick whose read failed: no state or action at this step.
        Gap { episode: u32, step: u32 },
        /// An episode ended.
        End {
            episode: u32,
            angle_error: f32,
            success: bool,
        },
        /// Records the logger had no room for, since the last such message.
        Dropped { dropped: u64 },
    }

    /// The JSON schema of message type `T`, as a channel's schema data.
    pub(super) fn schema<T: JsonSchema>() -> Vec<u8> {
        serde_json::to_vec(&schemars::schema_for!(T)).expect("a schema serialises")
    }
}

/// Object-safe JSON encoding of the message types, so one write closure takes any of them.
mod erased {
    /// A message that encodes itself as JSON.
    pub(super) trait Message {
        fn json(&self) -> Vec<u8>;
    }

    impl<T: serde::Serialize> Message for T {
        fn json(&self) -> Vec<u8> {
            serde_json::to_vec(self).expect("a message serialises")
        }
    }
}

/// One control tick, as the tick records it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TickRecord {
    /// Nanoseconds since the Unix epoch.
    pub time_ns: u64,
    /// Episode number.
    pub episode: u32,
    /// Step within the episode.
    pub step: u32,
    /// Joint angles, rad.
    pub joints: [f32; JOINTS],
    /// Joint velocities, rad/s.
    pub velocities: [f32; JOINTS],
    /// Joint currents, mA.
    pub currents: [f32; JOINTS],
    /// Valve angle, rad (counts turns).
    pub valve: f32,
    /// Valve velocity, rad/s.
    pub valve_velocity: f32,
    /// The state the policy saw.
    pub state: [f32; STATE_DIM],
    /// Its action.
    pub action: [f32; JOINTS],
    /// The joint targets sent, rad.
    pub targets: [f32; JOINTS],
    /// Goal angle, rad.
    pub goal: f32,
    /// Bus time of the read, µs.
    pub read_us: f32,
    /// Inference time, µs.
    pub infer_us: f32,
    /// Whole tick, µs.
    pub tick_us: f32,
    /// How late the tick started, µs.
    pub late_us: f32,
    /// Overruns so far.
    pub overruns: u32,
}

/// An episode event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EpisodeEvent {
    /// An episode started.
    Start {
        /// Episode number.
        episode: u32,
        /// Goal angle, rad.
        goal: f32,
        /// Valve angle at the start, rad.
        valve: f32,
    },
    /// A tick that failed (its read did not come back): no state or action at this step.
    Gap {
        /// Episode number.
        episode: u32,
        /// The step that has no record.
        step: u32,
    },
    /// An episode ended.
    End {
        /// Episode number.
        episode: u32,
        /// Final |wrap(goal − valve)|, rad.
        angle_error: f32,
        /// The task's success test.
        success: bool,
    },
}

/// The tick's end of the log.
pub struct LogSender {
    producer: rtrb::Producer<LogItem>,
    dropped: Arc<AtomicU64>,
}

/// Records travel by value: a tick record is a few hundred bytes, copied into the ring.
/// Boxing the large variant would put an allocation on the tick path.
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum LogItem {
    Tick(TickRecord),
    Episode(u64, EpisodeEvent),
}

impl LogSender {
    /// Queues a tick record; never blocks or allocates. Returns false if it was dropped.
    pub fn tick(&mut self, r: &TickRecord) -> bool {
        self.push(LogItem::Tick(*r))
    }

    /// Queues an episode event.
    pub fn episode(&mut self, time_ns: u64, e: EpisodeEvent) -> bool {
        self.push(LogItem::Episode(time_ns, e))
    }

    fn push(&mut self, item: LogItem) -> bool {
        match self.producer.push(item) {
            Ok(()) => true,
            Err(_) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Records dropped because the logger fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The logger thread.
pub struct Logger {
    thread: Option<JoinHandle<Result<LogStats, String>>>,
    path: PathBuf,
}

/// What the logger wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LogStats {
    /// Messages written.
    pub messages: u64,
    /// Chunks finished by the once-a-second flush.
    pub flushes: u64,
    /// Records the tick could not queue because the logger fell behind (each is also an
    /// `event: "dropped"` message in the log, where it happened).
    pub dropped: u64,
}

impl Logger {
    /// Creates `path` and starts the logger; `metadata` goes into the file's "run" metadata
    /// record (model hash, calibration, rate, versions).
    pub fn start(path: &Path, metadata: BTreeMap<String, String>) -> Result<(Logger, LogSender), String> {
        let file = File::create(path).map_err(|e| format!("cannot create log {}: {e}", path.display()))?;
        let (producer, mut consumer) = rtrb::RingBuffer::<LogItem>::new(4096);
        let dropped = Arc::new(AtomicU64::new(0));
        let dropped_in_thread = dropped.clone();
        let thread = std::thread::Builder::new()
            .name("mcap-logger".into())
            .spawn(move || -> Result<LogStats, String> {
                let err = |e: mcap::McapError| e.to_string();
                // Uncompressed, small chunks: a reader needs no codec, and a crash loses little.
                let opts = mcap::WriteOptions::new()
                    .compression(None)
                    .chunk_size(Some(64 * 1024))
                    .profile("visa");
                let mut w = mcap::Writer::with_options(BufWriter::new(file), opts).map_err(err)?;
                w.write_metadata(&mcap::records::Metadata {
                    name: "run".into(),
                    metadata,
                })
                .map_err(err)?;
                let none = BTreeMap::new();
                let channel = |w: &mut mcap::Writer<BufWriter<File>>, topic: &str, name: &str, schema: Vec<u8>| {
                    let s = w.add_schema(name, "jsonschema", &schema).map_err(err)?;
                    w.add_channel(s, topic, "json", &none).map_err(err)
                };
                let state = channel(
                    &mut w,
                    STATE_TOPIC,
                    "visa.ClawState",
                    messages::schema::<messages::ClawState>(),
                )?;
                let policy = channel(
                    &mut w,
                    POLICY_TOPIC,
                    "visa.Policy",
                    messages::schema::<messages::Policy>(),
                )?;
                let timing = channel(
                    &mut w,
                    TIMING_TOPIC,
                    "visa.Timing",
                    messages::schema::<messages::Timing>(),
                )?;
                let episode = channel(
                    &mut w,
                    EPISODE_TOPIC,
                    "visa.Episode",
                    messages::schema::<messages::Episode>(),
                )?;
                let mut stats = LogStats::default();
                let mut reported_drops = 0u64;
                let mut last_time = 0u64;
                let mut seq = 0u32;
                let mut last_flush = Instant::now();
                let mut write = |w: &mut mcap::Writer<BufWriter<File>>,
                                 ch: u16,
                                 t: u64,
                                 v: &dyn erased::Message,
                                 stats: &mut LogStats| {
                    seq = seq.wrapping_add(1);
                    let header = mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: seq,
                        log_time: t,
                        publish_time: t,
                    };
                    stats.messages += 1;
                    w.write_to_known_channel(&header, &v.json()).map_err(err)
                };
                loop {
                    let mut idle = true;
                    while let Ok(item) = consumer.pop() {
                        idle = false;
                        // Records the queue had no room for are said in the log itself, in order,
                        // so that a reader knows the file has holes and where they begin.
                        let drops = dropped_in_thread.load(Ordering::Relaxed);
                        if drops > reported_drops {
                            write(
                                &mut w,
                                episode,
                                last_time,
                                &messages::Episode::Dropped {
                                    dropped: drops - reported_drops,
                                },
                                &mut stats,
                            )?;
                            reported_drops = drops;
                        }
                        match item {
                            LogItem::Tick(r) => {
                                last_time = r.time_ns;
                                write(
                                    &mut w,
                                    state,
                                    r.time_ns,
                                    &messages::ClawState {
                                        episode: r.episode,
                                        step: r.step,
                                        joints: r.joints,
                                        velocities: r.velocities,
                                        currents_ma: r.currents,
                                        valve: r.valve,
                                        valve_velocity: r.valve_velocity,
                                    },
                                    &mut stats,
                                )?;
                                let g = r.goal as f64;
                                let v = r.valve as f64;
                                write(
                                    &mut w,
                                    policy,
                                    r.time_ns,
                                    &messages::Policy {
                                        episode: r.episode,
                                        step: r.step,
                                        state: r.state,
                                        action: r.action,
                                        targets: r.targets,
                                        goal: r.goal,
                                        desired_goal: [g.cos(), g.sin()],
                                        achieved_goal: [v.cos(), v.sin()],
                                    },
                                    &mut stats,
                                )?;
                                write(
                                    &mut w,
                                    timing,
                                    r.time_ns,
                                    &messages::Timing {
                                        read_us: r.read_us,
                                        infer_us: r.infer_us,
                                        tick_us: r.tick_us,
                                        late_us: r.late_us,
                                        overruns: r.overruns,
                                    },
                                    &mut stats,
                                )?;
                            }
                            LogItem::Episode(
                                t,
                                EpisodeEvent::Start {
                                    episode: e,
                                    goal,
                                    valve,
                                },
                            ) => {
                                write(
                                    &mut w,
                                    episode,
                                    t,
                                    &messages::Episode::Start {
                                        episode: e,
                                        goal,
                                        valve,
                                    },
                                    &mut stats,
                                )?;
                            }
                            LogItem::Episode(t, EpisodeEvent::Gap { episode: e, step }) => {
                                last_time = t;
                                write(
                                    &mut w,
                                    episode,
                                    t,
                                    &messages::Episode::Gap { episode: e, step },
                                    &mut stats,
                                )?;
                            }
                            LogItem::Episode(
                                t,
                                EpisodeEvent::End {
                                    episode: e,
                                    angle_error,
                                    success,
                                },
                            ) => {
                                write(
                                    &mut w,
                                    episode,
                                    t,
                                    &messages::Episode::End {
                                        episode: e,
                                        angle_error,
                                        success,
                                    },
                                    &mut stats,
                                )?;
                            }
                        }
                    }
                    if last_flush.elapsed() >= Duration::from_secs(1) {
                        w.flush().map_err(err)?;
                        stats.flushes += 1;
                        last_flush = Instant::now();
                    }
                    if consumer.is_abandoned() && consumer.is_empty() {
                        let drops = dropped_in_thread.load(Ordering::Relaxed);
                        if drops > reported_drops {
                            write(
                                &mut w,
                                episode,
                                last_time,
                                &messages::Episode::Dropped {
                                    dropped: drops - reported_drops,
                                },
                                &mut stats,
                            )?;
                        }
                        stats.dropped = drops;
                        w.finish().map_err(err)?;
                        return Ok(stats);
                    }
                    if idle {
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
            })
            .map_err(|e| format!("cannot start the logger thread: {e}"))?;
        Ok((
            Logger {
                thread: Some(thread),
                path: path.to_path_buf(),
            },
            LogSender { producer, dropped },
        ))
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Waits for the logger to drain and finish the file (drop the sender first).
    pub fn finish(mut self) -> Result<LogStats, String> {
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| "the logger thread panicked".to_string())?,
            None => Ok(LogStats::default()),
        }
    }
}

/// One episode as a log holds it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoggedEpisode {
    /// Episode number in the run.
    pub number: u32,
    /// The states the policy saw, one per tick.
    pub states: Vec<[f32; STATE_DIM]>,
    /// The actions it took.
    pub actions: Vec<[f32; JOINTS]>,
    /// (cos θ_g, sin θ_g) per tick.
    pub desired_goals: Vec<[f32; 2]>,
    /// (cos θ, sin θ) per tick.
    pub achieved_goals: Vec<[f32; 2]>,
    /// Joint angles per tick, rad.
    pub joints: Vec<[f32; JOINTS]>,
    /// Valve angle per tick, rad.
    pub valve: Vec<f32>,
    /// Joint velocities per tick, rad/s, as the servos report them (servo frame).
    pub velocities: Vec<[f32; JOINTS]>,
    /// Joint currents per tick, mA (servo frame).
    pub currents_ma: Vec<[f32; JOINTS]>,
    /// Valve velocity per tick, rad/s.
    pub valve_velocity: Vec<f32>,
    /// Log time of each tick's state, ns since the Unix epoch.
    pub times_ns: Vec<u64>,
    /// Joint targets sent at each tick, rad.
    pub targets: Vec<[f32; JOINTS]>,
    /// The step number of each tick above: consecutive except across a gap.
    pub steps: Vec<u32>,
    /// Steps the log says have no record (failed ticks), and where records were dropped.
    pub gaps: Vec<u32>,
    /// Whether the episode's end event is in the log (a crash can cut an episode short).
    pub complete: bool,
    /// Success, if the episode ended.
    pub success: Option<bool>,
}

impl LoggedEpisode {
    /// Index ranges of ticks whose steps follow one another without a gap: a transition
    /// (tick t → t + 1) is real only inside one of them.
    pub fn segments(&self) -> Vec<core::ops::Range<usize>> {
        let mut out = Vec::new();
        let mut start = 0;
        for i in 1..=self.steps.len() {
            if i == self.steps.len() || self.steps[i] != self.steps[i - 1] + 1 {
                out.push(start..i);
                start = i;
            }
        }
        out
    }

    /// Whether the episode's ticks run without a gap from step 0.
    pub fn contiguous(&self) -> bool {
        self.steps.first().is_none_or(|&s| s == 0) && self.segments().len() <= 1
    }
}

/// What a log file holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogContents {
    /// The run's metadata (model hash, calibration, rate, versions, layout).
    pub metadata: BTreeMap<String, String>,
    /// Episodes in order.
    pub episodes: Vec<LoggedEpisode>,
    /// Problems met, with where: a torn tail, malformed messages, dropped records.
    pub warnings: Vec<String>,
    /// Records the logger said it dropped.
    pub dropped: u64,
}

fn floats<const N: usize>(v: &serde_json::Value) -> Option<[f32; N]> {
    let a = v.as_array()?;
    if a.len() != N {
        return None;
    }
    let mut out = [0f32; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x.as_f64()? as f32;
    }
    Some(out)
}

/// One step's two messages, joined by (episode, step) rather than by arrival order.
#[derive(Default)]
struct StepParts {
    state: Option<(serde_json::Value, u64)>,
    policy: Option<serde_json::Value>,
}

/// An episode being read: its messages by step, and its end.
#[derive(Default)]
struct Pending {
    number: u32,
    steps: BTreeMap<u32, StepParts>,
    gaps: Vec<u32>,
    complete: bool,
    success: Option<bool>,
}

impl Pending {
    /// Assembles the episode from the steps that have both their state and their policy
    /// message; a step with only one of them is a gap, with a warning.
    fn finish(self, warnings: &mut Vec<String>) -> LoggedEpisode {
        let mut e = LoggedEpisode {
            number: self.number,
            complete: self.complete,
            success: self.success,
            gaps: self.gaps,
            ..LoggedEpisode::default()
        };
        for (step, parts) in self.steps {
            let (Some((st, time)), Some(p)) = (parts.state, parts.policy) else {
                warnings.push(format!(
                    "episode {} step {step}: only one of its state and policy messages; left out",
                    self.number
                ));
                e.gaps.push(step);
                continue;
            };
            let fields = (
                floats(&p["state"]),
                floats(&p["action"]),
                floats(&p["desired_goal"]),
                floats(&p["achieved_goal"]),
                floats(&st["joints"]),
                st["valve"].as_f64(),
            );
            let (Some(s), Some(a), Some(d), Some(g), Some(q), Some(valve)) = fields else {
                warnings.push(format!(
                    "episode {} step {step}: missing or malformed fields; left out",
                    self.number
                ));
                e.gaps.push(step);
                continue;
            };
            e.steps.push(step);
            e.states.push(s);
            e.actions.push(a);
            e.desired_goals.push(d);
            e.achieved_goals.push(g);
            e.targets.push(floats(&p["targets"]).unwrap_or([f32::NAN; JOINTS]));
            e.joints.push(q);
            e.valve.push(valve as f32);
            e.velocities
                .push(floats(&st["velocities"]).unwrap_or([f32::NAN; JOINTS]));
            e.currents_ma
                .push(floats(&st["currents_ma"]).unwrap_or([f32::NAN; JOINTS]));
            e.valve_velocity
                .push(st["valve_velocity"].as_f64().map_or(f32::NAN, |x| x as f32));
            e.times_ns.push(time);
        }
        e.gaps.sort_unstable();
        e.gaps.dedup();
        e
    }
}

/// Reads a run log message by message, without needing its summary section, so that the log
/// of a crashed run is read up to where it was cut. Malformed messages are skipped with a
/// warning naming the message. A tick's state and policy messages are joined by their
/// (episode, step), so a lost message leaves a gap, never a misaligned pair; gaps are listed
/// per episode ([`LoggedEpisode::gaps`], [`LoggedEpisode::segments`]).
pub fn read(bytes: &[u8]) -> Result<LogContents, String> {
    let mut out = LogContents::default();
    let stream = mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    let mut current: Option<Pending> = None;
    let mut dropped = 0u64;
    for (i, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                out.warnings
                    .push(format!("log ends early after message {i}: {e} (a crashed run?)"));
                break;
            }
        };
        let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) else {
            out.warnings
                .push(format!("message {i} on {}: not JSON", m.channel.topic));
            continue;
        };
        let topic = m.channel.topic.as_str();
        if topic != POLICY_TOPIC && topic != STATE_TOPIC && topic != EPISODE_TOPIC {
            continue;
        }
        if topic == EPISODE_TOPIC && v["event"] == "dropped" {
            let n = v["dropped"].as_u64().unwrap_or(1);
            dropped += n;
            out.warnings
                .push(format!("message {i}: the logger dropped {n} record(s) here"));
            continue;
        }
        let (Some(number), step) = (v["episode"].as_u64(), v["step"].as_u64()) else {
            out.warnings
                .push(format!("message {i} on {topic}: no episode number; skipped"));
            continue;
        };
        let number = number as u32;
        if current.as_ref().is_some_and(|c| c.number != number) {
            let done = current.take().expect("checked");
            out.episodes.push(done.finish(&mut out.warnings));
        }
        let e = current.get_or_insert_with(|| Pending {
            number,
            ..Pending::default()
        });
        match (topic, step) {
            (EPISODE_TOPIC, _) if v["event"] == "end" => {
                e.complete = true;
                e.success = v["success"].as_bool();
                let done = current.take().expect("just set");
                out.episodes.push(done.finish(&mut out.warnings));
            }
            (EPISODE_TOPIC, Some(step)) if v["event"] == "gap" => e.gaps.push(step as u32),
            (EPISODE_TOPIC, _) => {}
            (_, None) => out
                .warnings
                .push(format!("message {i} on {topic}: no step number; skipped")),
            (_, Some(step)) => {
                let parts = e.steps.entry(step as u32).or_default();
                let slot_taken = if topic == STATE_TOPIC {
                    parts.state.replace((v, m.log_time)).is_some()
                } else {
                    parts.policy.replace(v).is_some()
                };
                if slot_taken {
                    out.warnings.push(format!(
                        "message {i} on {topic}: step {step} of episode {number} twice; the later kept"
                    ));
                }
            }
        }
    }
    if let Some(done) = current.take() {
        out.episodes.push(done.finish(&mut out.warnings));
    }
    out.dropped = dropped;
    // Metadata sits in the data section too; read it the same tolerant way.
    if let Ok(records) = mcap::read::LinearReader::new(bytes) {
        for r in records {
            match r {
                Ok(mcap::records::Record::Metadata(md)) => out.metadata.extend(md.metadata),
                Ok(_) => {}
                Err(_) => break,
            }
        }
    }
    Ok(out)
}
