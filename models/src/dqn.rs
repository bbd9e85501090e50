//! Double DQN learning: the replay memory, the target computation and one gradient step.
//!
//! Oda & Joe-Wong, Section IV and "Streamlined DQN Training": experience replay of the
//! most recent 10,000 transitions, a target network, RMSProp. A transition is
//! semi-Markov — a vehicle decides, then earns `λ·pickups − dispatch minutes` until it
//! next decides, `Δ` minutes later — so its discount is `γ^Δ`. The Double-DQN target
//! picks the next action with the online network and values it with the target network,
//! both over the next state's sensible moves only:
//!
//! `y = r + γ^Δ · Q_target(s', argmax_{a' sensible} Q_online(s', a'))`
//!
//! and the loss is the Huber loss of `Q_online(s, a) − y`.

use crate::qnet::{ACTIONS, AUX_PLANES, MAIN_PLANES, MAIN_SIDE, NamedWeight, QModel};
use crate::rmsprop::{RmsProp, RmsPropConfig};
use crate::{ModelError, Result, device};
use candle_core::{D, Tensor};
use candle_nn::Optimizer;
use half::f16;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Values in one state's main planes.
pub const MAIN_LEN: usize = MAIN_PLANES.len() * MAIN_SIDE * MAIN_SIDE;
/// Values in one state's auxiliary planes.
pub const AUX_LEN: usize = AUX_PLANES.len() * ACTIONS;
/// Index of the sensibleness plane among the auxiliary planes.
pub const SENSIBLE_PLANE: usize = AUX_PLANES.len() - 1;

/// One vehicle's input, stored at half precision (a 10,000-transition memory of f32
/// states would take 0.8 GB).
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    main: Vec<f16>,
    aux: Vec<f16>,
}

impl State {
    /// From f32 planes (`MAIN_LEN` and `AUX_LEN` values).
    pub fn new(main: &[f32], aux: &[f32]) -> Self {
        assert_eq!(
            (main.len(), aux.len()),
            (MAIN_LEN, AUX_LEN),
            "state planes have the wrong size"
        );
        State {
            main: main.iter().map(|&v| f16::from_f32(v)).collect(),
            aux: aux.iter().map(|&v| f16::from_f32(v)).collect(),
        }
    }

    /// Whether action `a` is sensible in this state.
    pub fn sensible(&self, a: usize) -> bool {
        self.aux[SENSIBLE_PLANE * ACTIONS + a].to_f32() > 0.5
    }
}

impl State {
    /// Appends the state's half-precision bits (little endian) to `out`.
    pub fn write_bytes(&self, out: &mut Vec<u8>) {
        for v in self.main.iter().chain(&self.aux) {
            out.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }

    /// Reads a state written by [`State::write_bytes`] at `*at`, advancing it.
    pub fn read_bytes(bytes: &[u8], at: &mut usize) -> Result<Self> {
        let n = MAIN_LEN + AUX_LEN;
        let end = *at + 2 * n;
        let chunk = bytes
            .get(*at..end)
            .ok_or_else(|| ModelError::State("a stored state is cut short".into()))?;
        *at = end;
        let vals: Vec<f16> = chunk
            .chunks_exact(2)
            .map(|c| f16::from_bits(u16::from_le_bytes([c[0], c[1]])))
            .collect();
        Ok(State {
            main: vals[..MAIN_LEN].to_vec(),
            aux: vals[MAIN_LEN..].to_vec(),
        })
    }
}

fn take<const N: usize>(bytes: &[u8], at: &mut usize) -> Result<[u8; N]> {
    let chunk = bytes
        .get(*at..*at + N)
        .ok_or_else(|| ModelError::State("a stored replay memory is cut short".into()))?;
    *at += N;
    Ok(chunk.try_into().expect("length checked"))
}

/// One transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// The state decided in.
    pub state: State,
    /// The action taken (0..225).
    pub action: usize,
    /// Reward earned until the next decision.
    pub reward: f32,
    /// `γ^Δ` for the Δ minutes until the next decision.
    pub discount: f32,
    /// The state of the next decision.
    pub next: State,
}

/// The replay memory: the most recent `capacity` transitions, in a ring.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    items: Vec<Transition>,
    capacity: usize,
    next: usize,
    pushed: u64,
}

impl ReplayBuffer {
    /// An empty memory of `capacity` (> 0) transitions.
    pub fn new(capacity: usize) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        ReplayBuffer {
            items: Vec::with_capacity(capacity.min(4096)),
            capacity,
            next: 0,
            pushed: 0,
        }
    }

    /// Adds a transition, evicting the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
        self.pushed += 1;
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether it is empty.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Transitions ever pushed.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// The whole memory as bytes (capacity, ring position, count, transitions), for a
    /// resumable training state.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for v in [
            self.capacity as u64,
            self.next as u64,
            self.pushed,
            self.items.len() as u64,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for t in &self.items {
            out.extend_from_slice(&(t.action as u32).to_le_bytes());
            out.extend_from_slice(&t.reward.to_bits().to_le_bytes());
            out.extend_from_slice(&t.discount.to_bits().to_le_bytes());
            t.state.write_bytes(&mut out);
            t.next.write_bytes(&mut out);
        }
        out
    }

    /// A memory written by [`ReplayBuffer::to_bytes`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let mut at = 0;
        let mut word = || take::<8>(bytes, &mut at).map(u64::from_le_bytes);
        let (capacity, next, pushed, len) = (word()?, word()?, word()?, word()?);
        if capacity == 0 || len > capacity || next >= capacity {
            return Err(ModelError::State(format!(
                "replay memory of capacity {capacity} holding {len} at {next}"
            )));
        }
        let mut items = Vec::with_capacity(len as usize);
        for _ in 0..len {
            let action = u32::from_le_bytes(take::<4>(bytes, &mut at)?) as usize;
            let reward = f32::from_bits(u32::from_le_bytes(take::<4>(bytes, &mut at)?));
            let discount = f32::from_bits(u32::from_le_bytes(take::<4>(bytes, &mut at)?));
            let state = State::read_bytes(bytes, &mut at)?;
            let next = State::read_bytes(bytes, &mut at)?;
            items.push(Transition {
                state,
                action,
                reward,
                discount,
                next,
            });
        }
        Ok(ReplayBuffer {
            items,
            capacity: capacity as usize,
            next: next as usize,
            pushed,
        })
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample<'a>(&'a self, n: usize, rng: &mut ChaCha8Rng) -> Vec<&'a Transition> {
        assert!(!self.items.is_empty(), "sampling an empty replay memory");
        (0..n)
            .map(|_| &self.items[rng.random_range(0..self.items.len())])
            .collect()
    }
}

/// The Double-DQN targets of a batch, given the online and target networks' Q-values of
/// the next states (`b × 225`, row-major) and their sensible masks.
pub fn double_dqn_targets(
    rewards: &[f32],
    discounts: &[f32],
    q_online_next: &[f32],
    q_target_next: &[f32],
    sensible_next: &[bool],
) -> Vec<f32> {
    rewards
        .iter()
        .zip(discounts)
        .enumerate()
        .map(|(i, (r, g))| {
            let row = i * ACTIONS..(i + 1) * ACTIONS;
            let best = row.clone().filter(|&j| sensible_next[j]).max_by(|&a, &b| {
                q_online_next[a]
                    .total_cmp(&q_online_next[b])
                    .then(b.cmp(&a))
            });
            match best {
                Some(j) => r + g * q_target_next[j],
                None => *r,
            }
        })
        .collect()
}

/// Statistics of one gradient step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepStats {
    /// Huber loss of the batch.
    pub loss: f32,
    /// Mean over the batch of the largest sensible Q-value of its states.
    pub mean_max_q: f32,
}

/// A learner's resumable state ([`DqnLearner::export`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerState {
    /// Online weights: (name, shape, values), sorted by name.
    pub online: Vec<NamedWeight>,
    /// Target weights, the same way.
    pub target: Vec<NamedWeight>,
    /// RMSProp's squared-gradient average of each online weight, in the same order.
    pub optimiser: Vec<Vec<f32>>,
    /// Gradient steps taken.
    pub steps: u64,
}

/// Online and target networks with their optimiser.
pub struct DqnLearner {
    /// The network being trained (and acting).
    pub online: QModel,
    /// The slowly synced copy that values next states.
    pub target: QModel,
    opt: RmsProp,
    steps: u64,
    sync_every: u64,
}

impl std::fmt::Debug for DqnLearner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DqnLearner")
            .field("steps", &self.steps)
            .field("sync_every", &self.sync_every)
            .finish_non_exhaustive()
    }
}

fn stack(states: &[&State]) -> (Vec<f32>, Vec<f32>) {
    let mut main = Vec::with_capacity(states.len() * MAIN_LEN);
    let mut aux = Vec::with_capacity(states.len() * AUX_LEN);
    for s in states {
        main.extend(s.main.iter().map(|v| v.to_f32()));
        aux.extend(s.aux.iter().map(|v| v.to_f32()));
    }
    (main, aux)
}

impl DqnLearner {
    /// A learner around `online` (the target starts as its copy).
    pub fn new(online: QModel, lr: f64, sync_every: u64) -> Result<Self> {
        let target = QModel::new(&online.config(), 0, &online.sidecar.movi_version)?;
        target.copy_from(&online)?;
        let opt = RmsProp::new(
            online.vars(),
            RmsPropConfig {
                lr,
                ..Default::default()
            },
        )?;
        Ok(DqnLearner {
            online,
            target,
            opt,
            steps: 0,
            sync_every: sync_every.max(1),
        })
    }

    /// Gradient steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Everything a resumed training needs: online and target weights, the optimiser's
    /// squared-gradient average of each online weight (same order), and the step count.
    pub fn export(&self) -> Result<LearnerState> {
        let online = self.online.weights()?;
        let target = self.target.weights()?;
        let mut optimiser = Vec::with_capacity(online.len());
        for (name, _, _) in &online {
            let var = self.online.var(name).expect("listed by weights()");
            let sq = self.opt.state_of(&var).ok_or_else(|| {
                ModelError::State(format!("weight `{name}` has no optimiser state"))
            })?;
            optimiser.push(sq.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(LearnerState {
            online,
            target,
            optimiser,
            steps: self.steps,
        })
    }

    /// Restores [`DqnLearner::export`]'s output.
    pub fn import(&mut self, state: &LearnerState) -> Result<()> {
        self.online.set_weights(&state.online)?;
        self.target.set_weights(&state.target)?;
        if state.optimiser.len() != state.online.len() {
            return Err(ModelError::State(format!(
                "{} optimiser states for {} weights",
                state.optimiser.len(),
                state.online.len()
            )));
        }
        for ((name, dims, _), sq) in state.online.iter().zip(&state.optimiser) {
            let var = self
                .online
                .var(name)
                .expect("set_weights checked the names");
            let t = Tensor::from_slice(sq, dims.as_slice(), &device())?;
            if !self.opt.set_state_of(&var, t) {
                return Err(ModelError::State(format!(
                    "weight `{name}` is not optimised"
                )));
            }
        }
        self.steps = state.steps;
        Ok(())
    }

    /// One gradient step on a batch; syncs the target network every `sync_every` steps.
    pub fn train_step(&mut self, batch: &[&Transition]) -> Result<StepStats> {
        let b = batch.len();
        let states: Vec<&State> = batch.iter().map(|t| &t.state).collect();
        let nexts: Vec<&State> = batch.iter().map(|t| &t.next).collect();
        let (nm, na) = stack(&nexts);
        let q_online_next = self.online.q_values(&nm, &na)?;
        let q_target_next = self.target.q_values(&nm, &na)?;
        let sensible: Vec<bool> = nexts
            .iter()
            .flat_map(|s| (0..ACTIONS).map(|a| s.sensible(a)))
            .collect();
        let rewards: Vec<f32> = batch.iter().map(|t| t.reward).collect();
        let discounts: Vec<f32> = batch.iter().map(|t| t.discount).collect();
        let y = double_dqn_targets(
            &rewards,
            &discounts,
            &q_online_next,
            &q_target_next,
            &sensible,
        );

        let (sm, sa) = stack(&states);
        let dev = device();
        let main = Tensor::from_vec(sm, (b, MAIN_PLANES.len(), MAIN_SIDE, MAIN_SIDE), &dev)?;
        let aux = Tensor::from_vec(sa, (b, AUX_PLANES.len(), 15, 15), &dev)?;
        let q = self.online.net.forward_train(&main, &aux)?;
        let actions: Vec<u32> = batch.iter().map(|t| t.action as u32).collect();
        let idx = Tensor::from_vec(actions, (b, 1), &dev)?;
        let q_sa = q.gather(&idx, D::Minus1)?.squeeze(D::Minus1)?;
        let y = Tensor::from_vec(y, b, &dev)?;
        let diff = (q_sa - y)?;
        // Huber with δ = 1: 0.5·d² inside, |d| − 0.5 outside.
        let abs = diff.abs()?;
        let quad = abs.clamp(0f32, 1f32)?;
        let lin = (&abs - &quad)?;
        let loss = ((quad.sqr()? * 0.5)? + lin)?.mean_all()?;
        self.opt.backward_step(&loss)?;

        // Mean max sensible Q of the batch's states (the paper's training curve).
        let qv = q.flatten_all()?.to_vec1::<f32>()?;
        let mut max_sum = 0f64;
        for (i, s) in states.iter().enumerate() {
            let m = (0..ACTIONS)
                .filter(|&a| s.sensible(a))
                .map(|a| qv[i * ACTIONS + a])
                .fold(f32::NEG_INFINITY, f32::max);
            if m.is_finite() {
                max_sum += m as f64;
            }
        }
        self.steps += 1;
        if self.steps.is_multiple_of(self.sync_every) {
            self.target.copy_from(&self.online)?;
        }
        Ok(StepStats {
            loss: loss.to_scalar::<f32>()?,
            mean_max_q: (max_sum / b.max(1) as f64) as f32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qnet::{Config, STAY};
    use rand::SeedableRng;

    fn state(fill: f32, sensible: &[usize]) -> State {
        let main = vec![fill; MAIN_LEN];
        let mut aux = vec![0.0; AUX_LEN];
        for &a in sensible {
            aux[SENSIBLE_PLANE * ACTIONS + a] = 1.0;
        }
        State::new(&main, &aux)
    }

    #[test]
    fn replay_keeps_the_most_recent_and_samples_within() {
        let mut r = ReplayBuffer::new(3);
        for i in 0..5 {
            r.push(Transition {
                state: state(0.0, &[STAY]),
                action: i,
                reward: i as f32,
                discount: 1.0,
                next: state(0.0, &[STAY]),
            });
        }
        assert_eq!((r.len(), r.pushed()), (3, 5));
        let mut rewards: Vec<f32> = r.items.iter().map(|t| t.reward).collect();
        rewards.sort_by(f32::total_cmp);
        assert_eq!(rewards, vec![2.0, 3.0, 4.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let s = r.sample(100, &mut rng);
        assert_eq!(s.len(), 100);
        assert!(s.iter().all(|t| t.reward >= 2.0));
        // Same seed, same draws.
        let mut rng2 = ChaCha8Rng::seed_from_u64(1);
        let a: Vec<usize> = s.iter().map(|t| t.action).collect();
        let b: Vec<usize> = r.sample(100, &mut rng2).iter().map(|t| t.action).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn replay_memory_and_learner_state_round_trip_exactly() {
        let mut r = ReplayBuffer::new(3);
        for i in 0..4 {
            r.push(Transition {
                state: state(0.1 * i as f32, &[STAY, i]),
                action: i,
                reward: -0.37 * i as f32,
                discount: 0.98f32.powi(i as i32),
                next: state(0.3, &[STAY]),
            });
        }
        let back = ReplayBuffer::from_bytes(&r.to_bytes()).unwrap();
        assert_eq!(
            (back.items.clone(), back.next, back.pushed),
            (r.items.clone(), r.next, r.pushed)
        );
        assert!(ReplayBuffer::from_bytes(&r.to_bytes()[..100]).is_err());

        let online = QModel::new(&Config::default(), 3, "test").unwrap();
        let mut l = DqnLearner::new(online, 1e-3, 2).unwrap();
        let t = &r.items[0];
        for _ in 0..3 {
            l.train_step(&[t, t]).unwrap();
        }
        let saved = l.export().unwrap();
        let mut m =
            DqnLearner::new(QModel::new(&Config::default(), 9, "test").unwrap(), 1e-3, 2).unwrap();
        m.import(&saved).unwrap();
        assert_eq!(m.export().unwrap(), saved);
        // Both continue identically.
        let (a, b) = (
            l.train_step(&[t, t]).unwrap(),
            m.train_step(&[t, t]).unwrap(),
        );
        assert_eq!(a, b);
        assert_eq!(l.export().unwrap(), m.export().unwrap());
    }

    #[test]
    fn double_dqn_target_picks_with_online_and_values_with_target() {
        // Two samples. Online prefers action 3 in sample 0, but it is not sensible there:
        // the choice falls to action 5 (online's best sensible), valued by the target net.
        let mut on = vec![0.0; 2 * ACTIONS];
        let mut tg = vec![0.0; 2 * ACTIONS];
        on[3] = 9.0;
        on[5] = 4.0;
        on[7] = 1.0;
        tg[3] = 100.0;
        tg[5] = 2.0;
        tg[7] = 50.0;
        // Sample 1: nothing sensible — a terminal-like next state.
        let mut sensible = vec![false; 2 * ACTIONS];
        sensible[5] = true;
        sensible[7] = true;
        let y = double_dqn_targets(&[1.0, 3.0], &[0.5, 0.9], &on, &tg, &sensible);
        assert_eq!(y, vec![1.0 + 0.5 * 2.0, 3.0]);
    }

    #[test]
    fn learning_fits_a_fixed_target_and_is_deterministic() {
        let run = || {
            let online = QModel::new(&Config::default(), 3, "test").unwrap();
            let mut l = DqnLearner::new(online, 1e-3, 10).unwrap();
            // Reward 1 for STAY with no future (discount 0): Q(s, STAY) → 1.
            let t = Transition {
                state: state(0.5, &[STAY]),
                action: STAY,
                reward: 1.0,
                discount: 0.0,
                next: state(0.5, &[]),
            };
            let batch = vec![&t; 4];
            let first = l.train_step(&batch).unwrap();
            let mut last = first;
            for _ in 0..150 {
                last = l.train_step(&batch).unwrap();
            }
            (first, last)
        };
        let (first, last) = run();
        assert!(last.loss < first.loss * 0.1, "{first:?} -> {last:?}");
        assert!((last.mean_max_q - 1.0).abs() < 0.2, "{last:?}");
        assert_eq!(run(), (first, last));
    }
}
