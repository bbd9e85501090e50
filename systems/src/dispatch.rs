//! Stage Dispatch: ask the policy, carry out its orders.
//!
//! After the warm-up, whenever the policy says it is due, this stage builds the
//! [`FleetObservation`] at the end of the tick (vehicles sorted by id; supply, recent and
//! forecast demand per cell), calls [`DispatchPolicy::decide`] with the dispatch random
//! stream, and routes each valid order: the vehicle drives the route of the movement model
//! to its target in the travel-time provider's time (one batched call for all orders), as
//! `dispatched`, for at most `dispatch.max_move_min` (a longer move stops short).
//! Orders for unknown vehicles, for vehicles the policy may not command, duplicates and
//! non-finite targets are dropped and counted. The stage never looks at which policy runs.
//!
//! A policy may announce an order while it is still deciding
//! ([`FleetObservation::route_ahead`]): its route is then searched on rayon's pool at once,
//! and the order takes it if it was announced for exactly the same ends. The DQN decides
//! vehicle by vehicle on this thread while the pool's other thread would be idle; routing
//! its moves there took them off the serial path.
//!
//! [`DispatchPolicy::decide`]: movi_engine::policy::DispatchPolicy::decide

use crate::resources::{RouteSlot, Routing, RunFault, Settings, Space, VehicleEntities};
use bevy_ecs::prelude::*;
use glam::Vec2;
use movi_engine::EngineError;
use movi_engine::clock::SimClock;
use movi_engine::components::{Motion, Position, Trajectory, Vehicle, VehicleStatus};
use movi_engine::config::VehicleStateKind;
use movi_engine::demand::DemandMaps;
use movi_engine::events::{DispatchCommandsDropped, VehicleDispatched, VehicleStateChanged};
use movi_engine::grid::ServiceGrid;
use movi_engine::movement::Router;
use movi_engine::policy::{DispatchPolicy, FleetObservation, Policy, RoutesAhead, VehicleView};
use movi_engine::rng::DispatchRng;
use movi_engine::road::Route;
use movi_engine::travel_time::{LegQuery, TravelTimes};
use rayon::prelude::*;
use std::sync::{Arc, Mutex, OnceLock};

/// A dispatch target closer than this to the vehicle is not worth a trip, metres.
const MIN_DISPATCH_M: f32 = 1.0;

/// Whether the Dispatch stage of the current tick asks `policy`: after the warm-up, before
/// the end, when the policy says it is due.
pub fn decision_due(clock: &SimClock, policy: &dyn DispatchPolicy) -> bool {
    let now = clock.tick_end();
    now >= clock.warmup_end && now < clock.end && policy.is_due(clock)
}

/// Every vehicle as a policy sees it, sorted by id.
pub fn vehicle_views<'a>(
    grid: &ServiceGrid,
    vehicles: impl Iterator<Item = (&'a Vehicle, &'a Position, &'a VehicleStatus)>,
) -> Vec<VehicleView> {
    let mut views: Vec<VehicleView> = vehicles
        .map(|(v, pos, s)| VehicleView {
            id: v.id,
            pos: pos.0,
            cell: grid.cell_of_clamped(pos.0),
            state: s.state,
            free_at_s: s.free_at_s,
            free_at: s.free_at,
            last_dispatch_s: s.last_dispatch_s,
        })
        .collect();
    views.sort_by_key(|v| v.id);
    views
}

/// The observation at the end of the current tick (the decision instant).
pub fn observation<'a>(
    clock: &'a SimClock,
    space: &'a Space,
    routing: &'a Routing,
    maps: &'a DemandMaps,
    views: &'a [VehicleView],
    routes_ahead: Option<&'a dyn RoutesAhead>,
) -> FleetObservation<'a> {
    let now = clock.tick_end();
    FleetObservation {
        clock,
        now_s: now,
        calendar: clock.calendar(now),
        grid: &space.grid,
        regions: &space.regions,
        router: &routing.0,
        vehicles: views,
        idle_per_cell: &maps.idle,
        recent_requests_per_cell: &maps.recent,
        forecast_per_cell: &maps.forecast,
        forecast_horizon_s: maps.horizon_s,
        forecast_slots: &maps.slots,
        forecast_slot_s: maps.slot_s,
        routes_ahead,
    }
}

/// The routes of the orders a policy announces ([`FleetObservation::route_ahead`]),
/// searched on the pool in jobs of [`ROUTES_PER_JOB`] while it decides. Routes are pure
/// functions of their ends, so this is a cache: what it holds never changes a result. As
/// [`crate::resources::RideRoutes`], it starts nothing on a pool of one thread (the job
/// would wait for this thread, which is busy deciding) or for straight-line routes (not
/// worth a job), and a job holds its slot weakly (an order routed before its job ran
/// leaves the job nothing to do).
#[derive(Debug)]
struct MovesAhead<'a> {
    router: &'a Arc<Router>,
    views: &'a [VehicleView],
    bounds: (Vec2, Vec2),
    enabled: bool,
    state: Mutex<Announced>,
}

/// The routes announced so far, and those not yet handed to a job.
#[derive(Debug, Default)]
struct Announced {
    started: Vec<(u32, Vec2, Vec2, RouteSlot)>,
    batch: Vec<RouteJob>,
}

/// A route to search: its ends and its slot, held weakly.
type RouteJob = (Vec2, Vec2, std::sync::Weak<OnceLock<Route>>);

/// Announced routes handed to the pool in one job: a job (and the wake-up of the thread
/// that runs it) per route cost the deciding thread as much as the routes it took off it.
const ROUTES_PER_JOB: usize = 16;

impl<'a> MovesAhead<'a> {
    fn new(router: &'a Arc<Router>, views: &'a [VehicleView], grid: &ServiceGrid) -> Self {
        MovesAhead {
            router,
            views,
            bounds: (grid.min, grid.max()),
            enabled: rayon::current_num_threads() >= 2 && !matches!(**router, Router::Straight(_)),
            state: Mutex::new(Announced::default()),
        }
    }

    /// The ends an order of `vehicle` to `target` is routed between, as [`dispatch`]
    /// computes them; `None` where it routes nothing.
    fn ends(
        views: &[VehicleView],
        bounds: (Vec2, Vec2),
        vehicle: u32,
        target: Vec2,
    ) -> Option<(Vec2, Vec2)> {
        let from = views.get(vehicle as usize)?.pos;
        let to = target.clamp(bounds.0, bounds.1);
        // Written as the skip it was (`< MIN` skips), so that a NaN distance still routes.
        let near = from.distance(to) < MIN_DISPATCH_M;
        (target.is_finite() && !near).then_some((from, to))
    }

    /// The slots announced, the last one per vehicle, sorted by vehicle id (a vector the
    /// fleet's size per decision tick would be written whether anything was announced or
    /// not). The last batch is not handed out: the orders' own routing searches those.
    fn into_slots(self) -> Vec<(u32, Vec2, Vec2, Option<RouteSlot>)> {
        let mut started = self
            .state
            .into_inner()
            .expect("route-ahead lock poisoned")
            .started;
        // Latest first, then a stable sort and dedup keep each vehicle's latest.
        started.reverse();
        started.sort_by_key(|s| s.0);
        started.dedup_by_key(|s| s.0);
        started
            .into_iter()
            .map(|(v, from, to, slot)| (v, from, to, Some(slot)))
            .collect()
    }
}

/// The slot announced for `vehicle`'s route `from → to`, taken out of `slots` (sorted by
/// vehicle, [`MovesAhead::into_slots`]); `None` if none was, or for other ends.
fn take_slot(
    slots: &mut [(u32, Vec2, Vec2, Option<RouteSlot>)],
    vehicle: u32,
    from: Vec2,
    to: Vec2,
) -> Option<RouteSlot> {
    let i = slots.binary_search_by_key(&vehicle, |s| s.0).ok()?;
    let (_, f, t, slot) = &mut slots[i];
    (*f == from && *t == to).then(|| slot.take()).flatten()
}

impl RoutesAhead for MovesAhead<'_> {
    fn start(&self, vehicle: u32, target: Vec2) {
        if !self.enabled {
            return;
        }
        let Some((from, to)) = Self::ends(self.views, self.bounds, vehicle, target) else {
            return;
        };
        let slot: RouteSlot = Arc::new(OnceLock::new());
        let mut state = self.state.lock().expect("route-ahead lock poisoned");
        state.batch.push((from, to, Arc::downgrade(&slot)));
        state.started.push((vehicle, from, to, slot));
        if state.batch.len() >= ROUTES_PER_JOB {
            let jobs = std::mem::take(&mut state.batch);
            let router = self.router.clone();
            rayon::spawn(move || {
                for (from, to, slot) in jobs {
                    if let Some(slot) = slot.upgrade() {
                        slot.get_or_init(|| router.route(from, to));
                    }
                }
            });
        }
    }
}

/// The route of `slot` (announced for these ends), computed here if its job has not run;
/// without one, a fresh search.
fn take_route(router: &Router, slot: Option<RouteSlot>, from: Vec2, to: Vec2) -> Route {
    let Some(slot) = slot else {
        return router.route(from, to);
    };
    slot.get_or_init(|| router.route(from, to));
    match Arc::try_unwrap(slot) {
        Ok(cell) => cell.into_inner().expect("initialised above"),
        // Its job may hold it for a moment (while it searches).
        Err(shared) => shared.get().expect("initialised above").clone(),
    }
}

/// Asks the policy and applies its orders.
#[allow(clippy::too_many_arguments)]
pub fn dispatch(
    clock: Res<SimClock>,
    space: Res<Space>,
    routing: Res<Routing>,
    settings: Res<Settings>,
    travel: Res<TravelTimes>,
    maps: Res<DemandMaps>,
    ids: Res<VehicleEntities>,
    mut policy: ResMut<Policy>,
    mut rng: ResMut<DispatchRng>,
    mut fault: ResMut<RunFault>,
    mut vehicles: Query<(&Vehicle, &Position, &mut VehicleStatus, &mut Motion)>,
    mut dispatched: MessageWriter<VehicleDispatched>,
    mut changed: MessageWriter<VehicleStateChanged>,
    mut dropped: MessageWriter<DispatchCommandsDropped>,
) {
    if !decision_due(&clock, policy.0.as_ref()) {
        return;
    }
    let now = clock.tick_end();
    let views = vehicle_views(
        &space.grid,
        vehicles.iter().map(|(v, pos, s, _)| (v, pos, s)),
    );
    let ahead = MovesAhead::new(&routing.0, &views, &space.grid);
    let obs = observation(&clock, &space, &routing, &maps, &views, Some(&ahead));
    let calendar = obs.calendar;
    let decided = policy.0.decide(&obs, &mut rng.0);
    let mut ahead = ahead.into_slots();
    let orders = match decided {
        Ok(o) => o,
        Err(e) => {
            fault.raise(EngineError::Policy {
                policy: policy.0.name().to_string(),
                message: e.0,
            });
            return;
        }
    };
    if orders.is_empty() {
        return;
    }
    let commandable = policy.0.commandable().to_vec();
    let mut seen = vec![false; ids.0.len()];
    let mut invalid = 0u32;
    let mut legs = Vec::new();
    let mut plans = Vec::new();
    let (lo, hi) = (space.grid.min, space.grid.max());
    for order in orders {
        let id = order.vehicle as usize;
        let valid = id < ids.0.len()
            && !seen[id]
            && order.target.is_finite()
            && commandable.contains(&views[id].state)
            // A vehicle with a passenger job is never re-routed, whatever a policy claims.
            && matches!(views[id].state, VehicleStateKind::Idle | VehicleStateKind::Dispatched);
        if !valid {
            invalid += 1;
            continue;
        }
        seen[id] = true;
        let Some((from, target)) = MovesAhead::ends(&views, (lo, hi), order.vehicle, order.target)
        else {
            continue;
        };
        let slot = take_slot(&mut ahead, order.vehicle, from, target);
        plans.push((order.vehicle, from, target, slot));
    }
    if invalid > 0 {
        dropped.write(DispatchCommandsDropped {
            at_s: now as f64,
            count: invalid,
        });
    }
    let routes: Vec<Route> = plans
        .par_iter_mut()
        .map(|(_, from, to, slot)| take_route(&routing.0, slot.take(), *from, *to))
        .collect();
    for (&(_, from, to, _), route) in plans.iter().zip(&routes) {
        legs.push(LegQuery {
            from,
            to,
            when: calendar,
            road_distance_m: route.distance_m,
            road_time_s: route.time_s(),
        });
    }
    let times = travel.0.leg_times(&legs);
    assert_eq!(
        times.len(),
        legs.len(),
        "travel-time provider answered the wrong number of legs"
    );
    let at = now as f64;
    let max_move_s = settings.config.dispatch.max_move_min as f64 * 60.0;
    for (((vehicle_id, _, _, _), route), secs) in plans.into_iter().zip(routes).zip(times) {
        assert!(
            secs.is_finite() && secs > 0.0,
            "travel-time provider gave {secs} s for a dispatch of vehicle {vehicle_id}"
        );
        let (_, _, mut status, mut motion) = vehicles
            .get_mut(ids.0[vehicle_id as usize])
            .expect("vehicle entities are never despawned");
        let from_state = status.state;
        let from = route.points[0];
        // A move lasts at most `dispatch.max_move_min`: a longer one ends where the
        // vehicle is when the time is up (the original simulator's 15-minute cap).
        let traj = Trajectory::stretched(&route.points, &route.cum_time_s, at, secs as f64)
            .cut_at(at + max_move_s);
        let to = traj.end();
        let arrive = traj.arrive_s();
        motion.0 = Some(traj);
        *status = VehicleStatus {
            state: VehicleStateKind::Dispatched,
            since_s: at,
            job: None,
            free_at_s: arrive,
            free_at: to,
            last_dispatch_s: at,
        };
        dispatched.write(VehicleDispatched {
            vehicle: vehicle_id,
            at_s: at,
            from,
            to,
            arrive_s: arrive,
        });
        if from_state != VehicleStateKind::Dispatched {
            changed.write(VehicleStateChanged {
                vehicle: vehicle_id,
                at_s: at,
                from: from_state,
                to: VehicleStateKind::Dispatched,
                position: from,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use movi_engine::config::{MovementModel, SimConfig};
    use movi_engine::scenario::Scenario;

    /// Announced routes are searched by the pool's other thread while this one goes on,
    /// and an order for exactly those ends takes the route searched there: the same route.
    #[test]
    fn announced_routes_are_searched_on_the_pool_and_taken_for_the_same_ends() {
        let mut c = SimConfig::default();
        c.movement.model = MovementModel::Road;
        let s = Scenario::synthetic(&c).unwrap();
        let router = Arc::new(s.router(&c).unwrap());
        let (lo, hi) = (s.grid.min, s.grid.max());
        let views: Vec<VehicleView> = (0..40u32)
            .map(|id| {
                let f = id as f32 / 40.0;
                let pos = lo + (hi - lo) * Vec2::new(f, 0.3);
                VehicleView {
                    id,
                    pos,
                    cell: s.grid.cell_of_clamped(pos),
                    state: VehicleStateKind::Idle,
                    free_at_s: 0.0,
                    free_at: pos,
                    last_dispatch_s: f64::NEG_INFINITY,
                }
            })
            .collect();
        let target = |id: u32| lo + (hi - lo) * Vec2::new(1.0 - id as f32 / 40.0, 0.8);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| {
            let ahead = MovesAhead::new(&router, &views, &s.grid);
            assert!(ahead.enabled);
            for id in 0..40 {
                ahead.start(id, target(id));
            }
            let mut slots = ahead.into_slots();
            assert_eq!(slots.len(), 40);
            let filled =
                |s: &(u32, Vec2, Vec2, Option<RouteSlot>)| s.3.as_ref().unwrap().get().is_some();
            // Two full jobs of 16 were handed out; the last 8 are left to the orders.
            let waited = std::time::Instant::now();
            while !slots[..32].iter().all(filled) {
                assert!(waited.elapsed().as_secs() < 60, "the jobs never ran");
                std::thread::yield_now();
            }
            assert!(!slots[32..].iter().any(filled));
            for id in 0..40u32 {
                let (from, to) = (views[id as usize].pos, target(id));
                // Other ends are never served from the slot, and do not take it.
                assert!(take_slot(&mut slots, id, to, from).is_none());
                let slot = take_slot(&mut slots, id, from, to);
                assert!(slot.is_some(), "vehicle {id}'s slot");
                let want = router.route(from, to);
                let got = take_route(&router, slot, from, to);
                assert_eq!((got.points, got.cum_time_s), (want.points, want.cum_time_s));
                assert!(take_slot(&mut slots, id, from, to).is_none(), "taken once");
            }
        });
    }
}
