//! A resumable DQN training state (`movi train dqn --checkpoint-every N`, `--resume`).
//!
//! One file, written under a temporary name and renamed, so an interruption leaves the
//! previous state whole: a JSON header (format, the run's config as TOML, seed, network
//! architecture, step, episode and the instant within it, RNG positions, the sizes of the
//! blobs that follow) and binary blobs — online and target weights, RMSProp's averages,
//! the replay memory, the training log, the acting policy's per-vehicle state (decision
//! times, open transitions with their states) and the episode's dispatch orders so far.
//! Floats travel as their bits, never through JSON.
//!
//! The simulation itself is not saved: a resumed training rebuilds the episode's day
//! (a pure function of config, seed and day) and replays the recorded orders up to the
//! saved instant — the environment is deterministic given its orders, and the learning
//! policy draws its exploration from the trainer's own stream — then restores the policy's
//! state and goes on. The result is bit-identical to an uninterrupted training.

use super::DecisionCounts;
use super::reward::{Ledger, Open};
use super::train::StepLog;
use crate::error::SystemsError;
use movi_engine::config::VehicleStateKind;
use movi_engine::policy::DispatchCommand;
use movi_models::dqn::{LearnerState, State};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

/// The file format this build writes and reads.
pub const FORMAT: &str = "movi-dqn-state/1";
const MAGIC: &[u8; 16] = b"movi-dqn-state\n\0";

/// An episode's dispatch orders so far: (tick instant, order).
pub type EpisodeOrders = Vec<(i64, DispatchCommand)>;

/// What the acting policy hands over at a checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicySnapshot {
    /// The tick it was taken at (after that tick's decisions), seconds.
    pub now_s: i64,
    /// Each vehicle's last decision, seconds.
    pub last_decision: Vec<f64>,
    /// Open transitions.
    pub ledger: Ledger<State>,
    /// Decisions so far in the episode.
    pub counts: DecisionCounts,
}

/// Everything in a state file.
#[derive(Debug)]
pub struct TrainingState {
    /// `SimConfig::to_toml_string()` of the training run.
    pub config_toml: String,
    /// The training seed.
    pub seed: u64,
    /// The network architecture, as JSON.
    pub net: serde_json::Value,
    /// Steps taken.
    pub step: u64,
    /// The episode (day) in progress.
    pub day: u64,
    /// Replay-sampling stream.
    pub rng: ChaCha8Rng,
    /// Exploration stream (α and ε draws).
    pub act_rng: ChaCha8Rng,
    /// Learner weights and optimiser.
    pub learner: LearnerState,
    /// The replay memory, as `ReplayBuffer::to_bytes`.
    pub replay: Vec<u8>,
    /// The training log so far.
    pub log: Vec<StepLog>,
    /// The acting policy's state.
    pub policy: PolicySnapshot,
    /// The episode's dispatch orders up to `policy.now_s`: (tick instant, order).
    pub commands: EpisodeOrders,
}

/// `FILE.state` beside a checkpoint `FILE.safetensors`.
pub fn state_path(out: &Path) -> PathBuf {
    out.with_extension("state")
}

fn rng_json(r: &ChaCha8Rng) -> serde_json::Value {
    let seed: String = r.get_seed().iter().map(|b| format!("{b:02x}")).collect();
    serde_json::json!({
        "seed": seed,
        "stream": r.get_stream().to_string(),
        "word_pos": r.get_word_pos().to_string(),
    })
}

fn rng_from(v: &serde_json::Value) -> Option<ChaCha8Rng> {
    use rand::SeedableRng;
    let hex = v.get("seed")?.as_str()?;
    let mut seed = [0u8; 32];
    if hex.len() != 64 {
        return None;
    }
    for (i, b) in seed.iter_mut().enumerate() {
        *b = u8::from_str_radix(hex.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    let mut r = ChaCha8Rng::from_seed(seed);
    r.set_stream(v.get("stream")?.as_str()?.parse().ok()?);
    r.set_word_pos(v.get("word_pos")?.as_str()?.parse().ok()?);
    Some(r)
}

/// A byte writer of little-endian values.
#[derive(Default)]
struct Bytes(Vec<u8>);

impl Bytes {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_bits().to_le_bytes());
    }
    fn opt_f32(&mut self, v: Option<f32>) {
        self.0.push(v.is_some() as u8);
        self.f32(v.unwrap_or(0.0));
    }
}

/// A reader matching [`Bytes`].
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'static str,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let s = self
            .bytes
            .get(self.at..self.at + n)
            .ok_or_else(|| format!("the {} blob is cut short", self.what))?;
        self.at += n;
        Ok(s)
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(
            self.take(8)?.try_into().expect("8 bytes"),
        ))
    }
    fn f64(&mut self) -> Result<f64, String> {
        self.u64().map(f64::from_bits)
    }
    fn f32(&mut self) -> Result<f32, String> {
        Ok(f32::from_bits(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        )))
    }
    fn opt_f32(&mut self) -> Result<Option<f32>, String> {
        let some = self.take(1)?[0] == 1;
        let v = self.f32()?;
        Ok(some.then_some(v))
    }
}

fn weights_blob(w: &[movi_models::qnet::NamedWeight]) -> Vec<u8> {
    let mut b = Bytes::default();
    for (_, _, vals) in w {
        vals.iter().for_each(|v| b.f32(*v));
    }
    b.0
}

fn log_blob(log: &[StepLog]) -> Vec<u8> {
    let mut b = Bytes::default();
    for l in log {
        b.u64(l.step);
        b.opt_f32(l.loss);
        b.opt_f32(l.mean_max_q);
        b.f64(l.epsilon);
        b.f64(l.alpha);
        b.u64(l.replay as u64);
        b.u64(l.decisions);
        b.u64(l.sat_out);
    }
    b.0
}

const STATES: [VehicleStateKind; 4] = [
    VehicleStateKind::Idle,
    VehicleStateKind::Dispatched,
    VehicleStateKind::EnRoute,
    VehicleStateKind::Occupied,
];

fn policy_blob(p: &PolicySnapshot) -> Vec<u8> {
    let mut b = Bytes::default();
    b.u64(p.now_s as u64);
    let c = p.counts;
    for v in [
        c.decisions,
        c.moves,
        c.map_passes,
        c.window_passes,
        c.sat_out,
    ] {
        b.u64(v);
    }
    b.u64(p.last_decision.len() as u64);
    p.last_decision.iter().for_each(|v| b.f64(*v));
    let l = &p.ledger;
    b.f64(l.last_obs_s);
    b.u64(l.previous.len() as u64);
    for s in &l.previous {
        b.0.push(
            STATES
                .iter()
                .position(|k| k == s)
                .expect("every state listed") as u8,
        );
    }
    b.u64(l.open.len() as u64);
    for o in &l.open {
        b.0.push(o.is_some() as u8);
        if let Some(o) = o {
            b.u64(o.action as u64);
            b.f64(o.at_s);
            b.u64(o.pickups as u64);
            b.f64(o.dispatch_s);
            b.0.push(o.dispatch_from.is_some() as u8);
            b.f64(o.dispatch_from.unwrap_or(0.0));
            o.state.write_bytes(&mut b.0);
        }
    }
    b.0
}

fn read_policy(bytes: &[u8]) -> Result<PolicySnapshot, String> {
    let mut r = Reader {
        bytes,
        at: 0,
        what: "policy",
    };
    let now_s = r.u64()? as i64;
    let counts = DecisionCounts {
        decisions: r.u64()?,
        moves: r.u64()?,
        map_passes: r.u64()?,
        window_passes: r.u64()?,
        sat_out: r.u64()?,
    };
    let n = r.u64()? as usize;
    let last_decision = (0..n).map(|_| r.f64()).collect::<Result<_, _>>()?;
    let last_obs_s = r.f64()?;
    let n = r.u64()? as usize;
    let previous = (0..n)
        .map(|_| {
            let k = r.take(1)?[0] as usize;
            STATES
                .get(k)
                .copied()
                .ok_or_else(|| format!("vehicle state {k}"))
        })
        .collect::<Result<_, _>>()?;
    let n = r.u64()? as usize;
    let mut open = Vec::with_capacity(n);
    for _ in 0..n {
        if r.take(1)?[0] == 0 {
            open.push(None);
            continue;
        }
        let action = r.u64()? as usize;
        let at_s = r.f64()?;
        let pickups = r.u64()? as u32;
        let dispatch_s = r.f64()?;
        let has_from = r.take(1)?[0] == 1;
        let from = r.f64()?;
        let mut at = r.at;
        let state = State::read_bytes(bytes, &mut at).map_err(|e| e.to_string())?;
        r.at = at;
        open.push(Some(Open {
            state,
            action,
            at_s,
            pickups,
            dispatch_s,
            dispatch_from: has_from.then_some(from),
        }));
    }
    Ok(PolicySnapshot {
        now_s,
        last_decision,
        ledger: Ledger {
            open,
            previous,
            last_obs_s,
        },
        counts,
    })
}

fn commands_blob(c: &[(i64, DispatchCommand)]) -> Vec<u8> {
    let mut b = Bytes::default();
    for (t, cmd) in c {
        b.u64(*t as u64);
        b.u64(cmd.vehicle as u64);
        b.f32(cmd.target.x);
        b.f32(cmd.target.y);
    }
    b.0
}

impl TrainingState {
    /// Writes the state to `path` atomically (a temporary file, then a rename).
    pub fn write(&self, path: &Path) -> Result<(), SystemsError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| movi_engine::EngineError::Io { path: p, source }
        };
        let blobs: Vec<(&str, Vec<u8>)> = vec![
            ("online", weights_blob(&self.learner.online)),
            ("target", weights_blob(&self.learner.target)),
            ("optimiser", {
                let mut b = Bytes::default();
                self.learner
                    .optimiser
                    .iter()
                    .flatten()
                    .for_each(|v| b.f32(*v));
                b.0
            }),
            ("replay", self.replay.clone()),
            ("log", log_blob(&self.log)),
            ("policy", policy_blob(&self.policy)),
            ("commands", commands_blob(&self.commands)),
        ];
        let shapes: Vec<serde_json::Value> = self
            .learner
            .online
            .iter()
            .map(|(n, d, _)| serde_json::json!([n, d]))
            .collect();
        let header = serde_json::json!({
            "format": FORMAT,
            "config_toml": self.config_toml,
            "seed": self.seed,
            "net": self.net,
            "step": self.step,
            "day": self.day,
            "now_s": self.policy.now_s,
            "learner_steps": self.learner.steps,
            "log_rows": self.log.len(),
            "commands": self.commands.len(),
            "rng": rng_json(&self.rng),
            "act_rng": rng_json(&self.act_rng),
            "weights": shapes,
            "blobs": blobs.iter().map(|(n, b)| serde_json::json!([n, b.len()])).collect::<Vec<_>>(),
        });
        let head = serde_json::to_vec(&header).expect("the header serialises");
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(dir))?;
        }
        let tmp = path.with_extension("state.tmp");
        {
            use std::io::Write;
            let file = std::fs::File::create(&tmp).map_err(io(&tmp))?;
            let mut w = std::io::BufWriter::new(file);
            w.write_all(MAGIC).map_err(io(&tmp))?;
            w.write_all(&(head.len() as u64).to_le_bytes())
                .map_err(io(&tmp))?;
            w.write_all(&head).map_err(io(&tmp))?;
            for (_, b) in &blobs {
                w.write_all(b).map_err(io(&tmp))?;
            }
            let file = w.into_inner().map_err(|e| io(&tmp)(e.into_error()))?;
            file.sync_all().map_err(io(&tmp))?;
        }
        std::fs::rename(&tmp, path).map_err(io(path))?;
        Ok(())
    }

    /// Reads a state written by [`TrainingState::write`].
    pub fn read(path: &Path) -> Result<Self, SystemsError> {
        let bad =
            |m: String| SystemsError::Scenario(format!("training state {}: {m}", path.display()));
        let bytes = std::fs::read(path).map_err(|source| movi_engine::EngineError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if bytes.len() < 24 || &bytes[..16] != MAGIC {
            return Err(bad(format!("not a `{FORMAT}` file")));
        }
        let n = u64::from_le_bytes(bytes[16..24].try_into().expect("8 bytes")) as usize;
        let head: serde_json::Value = bytes
            .get(24..24 + n)
            .and_then(|h| serde_json::from_slice(h).ok())
            .ok_or_else(|| bad("unreadable header".into()))?;
        if head["format"] != FORMAT {
            return Err(bad(format!(
                "format {}, this build reads {FORMAT}",
                head["format"]
            )));
        }
        let mut at = 24 + n;
        let mut blobs = std::collections::BTreeMap::new();
        for b in head["blobs"]
            .as_array()
            .ok_or_else(|| bad("no blob list".into()))?
        {
            let (name, len) = (
                b[0].as_str().unwrap_or(""),
                b[1].as_u64().unwrap_or(0) as usize,
            );
            let blob = bytes
                .get(at..at + len)
                .ok_or_else(|| bad(format!("blob `{name}` is cut short")))?;
            blobs.insert(name.to_string(), blob);
            at += len;
        }
        let blob = |name: &str| {
            blobs
                .get(name)
                .copied()
                .ok_or_else(|| bad(format!("no `{name}` blob")))
        };
        let int = |k: &str| head[k].as_u64().ok_or_else(|| bad(format!("no `{k}`")));
        let shapes: Vec<(String, Vec<usize>)> = serde_json::from_value(head["weights"].clone())
            .map_err(|e| bad(format!("weights: {e}")))?;
        let floats = |name: &str, what: &'static str| -> Result<Vec<f32>, SystemsError> {
            let b = blob(name)?;
            let mut r = Reader {
                bytes: b,
                at: 0,
                what,
            };
            (0..b.len() / 4)
                .map(|_| r.f32())
                .collect::<Result<_, _>>()
                .map_err(bad)
        };
        let split = |flat: Vec<f32>| -> Result<Vec<Vec<f32>>, SystemsError> {
            let mut out = Vec::new();
            let mut i = 0;
            for (_, d) in &shapes {
                let k: usize = d.iter().product();
                out.push(
                    flat.get(i..i + k)
                        .ok_or_else(|| bad("weights cut short".into()))?
                        .to_vec(),
                );
                i += k;
            }
            Ok(out)
        };
        let named = |vals: Vec<Vec<f32>>| {
            shapes
                .iter()
                .zip(vals)
                .map(|((n, d), v)| (n.clone(), d.clone(), v))
                .collect::<Vec<_>>()
        };
        let learner = LearnerState {
            online: named(split(floats("online", "online weights")?)?),
            target: named(split(floats("target", "target weights")?)?),
            optimiser: split(floats("optimiser", "optimiser")?)?,
            steps: int("learner_steps")?,
        };
        let mut r = Reader {
            bytes: blob("log")?,
            at: 0,
            what: "log",
        };
        let log = (0..int("log_rows")?)
            .map(|_| -> Result<StepLog, String> {
                Ok(StepLog {
                    step: r.u64()?,
                    loss: r.opt_f32()?,
                    mean_max_q: r.opt_f32()?,
                    epsilon: r.f64()?,
                    alpha: r.f64()?,
                    replay: r.u64()? as usize,
                    decisions: r.u64()?,
                    sat_out: r.u64()?,
                })
            })
            .collect::<Result<_, _>>()
            .map_err(bad)?;
        let mut r = Reader {
            bytes: blob("commands")?,
            at: 0,
            what: "commands",
        };
        let commands = (0..int("commands")?)
            .map(|_| -> Result<(i64, DispatchCommand), String> {
                let t = r.u64()? as i64;
                let vehicle = r.u64()? as u32;
                let (x, y) = (r.f32()?, r.f32()?);
                Ok((
                    t,
                    DispatchCommand {
                        vehicle,
                        target: glam::Vec2::new(x, y),
                    },
                ))
            })
            .collect::<Result<_, _>>()
            .map_err(bad)?;
        Ok(TrainingState {
            config_toml: head["config_toml"].as_str().unwrap_or("").to_string(),
            seed: int("seed")?,
            net: head["net"].clone(),
            step: int("step")?,
            day: int("day")?,
            rng: rng_from(&head["rng"]).ok_or_else(|| bad("unreadable rng".into()))?,
            act_rng: rng_from(&head["act_rng"]).ok_or_else(|| bad("unreadable act_rng".into()))?,
            learner,
            replay: blob("replay")?.to_vec(),
            log,
            policy: read_policy(blob("policy")?).map_err(bad)?,
            commands,
        })
    }
}

/// The config fields (dotted keys) whose values differ between two `to_toml_string()`
/// outputs, with both values; `dqn.train_steps` may differ (a resume may train longer).
pub fn differing_fields(saved: &str, now: &str) -> Vec<String> {
    let show = |v: Option<String>| v.unwrap_or_else(|| "unset".into());
    movi_engine::config::field_changes(saved, now)
        .into_iter()
        .filter(|(k, _, _)| k != "dqn.train_steps")
        .map(|(k, a, b)| format!("{k} (state: {}, now: {})", show(a), show(b)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::config::SimConfig;

    #[test]
    fn differing_fields_are_named_with_both_values() {
        let a = SimConfig::default();
        let mut b = a.clone();
        b.fleet.size = 900;
        b.dqn.learning_rate = 1e-3;
        b.dqn.train_steps = 99;
        let d = differing_fields(&a.to_toml_string(), &b.to_toml_string());
        assert_eq!(d.len(), 2, "{d:?}");
        assert!(
            d[0].starts_with("dqn.learning_rate (state: 0.00025"),
            "{d:?}"
        );
        assert_eq!(d[1], "fleet.size (state: 800, now: 900)");
    }
}
