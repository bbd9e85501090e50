//! Range checks of every configuration value ([`SimConfig::validate`]).

use super::*;

impl SimConfig {
    /// Checks every value's range. Called by every constructor of a config.
    pub fn validate(&self) -> Result<()> {
        fn bad(field: &str, value: impl ToString, expected: &str) -> Result<()> {
            Err(EngineError::ConfigValue {
                field: field.into(),
                value: value.to_string(),
                expected: expected.into(),
            })
        }
        self.start_time()?;
        // TOML integers are signed 64-bit: a larger seed could not be written to the
        // manifest, so it could not be replayed.
        if self.seed > i64::MAX as u64 {
            return bad(
                "seed",
                self.seed,
                "at most 9223372036854775807 (2^63 - 1: the manifest's TOML stores signed 64-bit integers)",
            );
        }
        let s = &self.sim;
        if s.duration_min > MAX_DURATION_MIN {
            return bad(
                "sim.duration_min",
                s.duration_min,
                &format!(
                    "at most {MAX_DURATION_MIN} minutes ({} days)",
                    MAX_DURATION_MIN / 1440
                ),
            );
        }
        if s.step_s == 0 || 3600 % s.step_s != 0 {
            return bad("sim.step_s", s.step_s, "a positive divisor of 3600 seconds");
        }
        if s.duration_min == 0 || !(s.duration_min as u64 * 60).is_multiple_of(s.step_s as u64) {
            return bad(
                "sim.duration_min",
                s.duration_min,
                "a positive whole number of steps",
            );
        }
        if s.warmup_min >= s.duration_min {
            return bad(
                "sim.warmup_min",
                s.warmup_min,
                &format!(
                    "a warm-up shorter than the run (sim.duration_min = {})",
                    s.duration_min
                ),
            );
        }
        if self.fleet.size == 0 {
            return bad("fleet.size", 0, "at least one vehicle");
        }
        let m = &self.matching;
        if !(m.max_pickup_km.is_finite() && m.max_pickup_km > 0.0) {
            return bad(
                "matching.max_pickup_km",
                m.max_pickup_km,
                "a positive distance",
            );
        }
        if let Some(eta) = m.max_pickup_eta_min
            && !(eta.is_finite() && eta > 0.0)
        {
            return bad(
                "matching.max_pickup_eta_min",
                eta,
                "a positive number of minutes",
            );
        }
        if m.matchable.is_empty() || m.matchable.contains(&VehicleStateKind::Occupied) {
            return bad(
                "matching.matchable",
                format!("{:?}", m.matchable),
                "a non-empty list of idle, dispatched, en_route (occupied vehicles cannot be matched)",
            );
        }
        if m.matchable.contains(&VehicleStateKind::EnRoute) {
            return bad(
                "matching.matchable",
                "en_route",
                "idle and/or dispatched: a vehicle already driving to a pickup is taken",
            );
        }
        let d = &self.dispatch;
        if !(d.lambda.is_finite() && d.lambda >= 0.0) {
            return bad("dispatch.lambda", d.lambda, "a non-negative penalty");
        }
        if d.horizon == 0 || d.horizon > MAX_HORIZON {
            return bad(
                "dispatch.horizon",
                d.horizon,
                &format!(
                    "1..={MAX_HORIZON} cycles (RHC's LP grows with T: at T = 100 one solve takes minutes)"
                ),
            );
        }
        if d.cycle_min == 0 || !(d.cycle_min as u64 * 60).is_multiple_of(s.step_s as u64) {
            return bad(
                "dispatch.cycle_min",
                d.cycle_min,
                "a positive whole number of steps",
            );
        }
        if d.region_cells == 0 {
            return bad("dispatch.region_cells", 0, "at least one cell");
        }
        if !(d.max_move_min.is_finite() && d.max_move_min > 0.0) {
            return bad(
                "dispatch.max_move_min",
                d.max_move_min,
                "a positive number of minutes",
            );
        }
        self.movement.validate()?;
        let dm = &self.demand;
        if dm.horizon_min == 0
            || dm.update_min == 0
            || !(dm.update_min as u64 * 60).is_multiple_of(s.step_s as u64)
        {
            return bad(
                "demand.update_min",
                dm.update_min,
                "positive horizon_min, and update_min a whole number of steps",
            );
        }
        if let Some(k) = dm.scale
            && !(k.is_finite() && k > 0.0)
        {
            return bad(
                "demand.scale",
                k,
                "a positive multiple of the recorded rate",
            );
        }
        if !(dm.kernel_m.is_finite() && dm.kernel_m >= 0.0) {
            return bad(
                "demand.kernel_m",
                dm.kernel_m,
                "a non-negative distance in metres",
            );
        }
        if !self.dispatch.cycle_min.is_multiple_of(dm.update_min) {
            return bad(
                "dispatch.cycle_min",
                self.dispatch.cycle_min,
                "a multiple of demand.update_min, so every decision sees a forecast made at its own time",
            );
        }
        let r = &self.rhc;
        if !(r.gamma > 0.0 && r.gamma <= 1.0) {
            return bad("rhc.gamma", r.gamma, "a discount in (0, 1]");
        }
        if r.grid_region_cells == 0 {
            return bad("rhc.grid_region_cells", 0, "at least 1");
        }
        if r.max_neighbours == 0 {
            return bad("rhc.max_neighbours", 0, "at least 1");
        }
        if !["auto", "zones", "grid"].contains(&r.regions.as_str()) {
            return bad("rhc.regions", &r.regions, "auto, zones or grid");
        }
        if let Some(t) = r.time_limit_s
            && !(t.is_finite() && t > 0.0)
        {
            return bad("rhc.time_limit_s", t, "a positive number of seconds");
        }
        if !(0.0..1.0).contains(&r.min_share) {
            return bad("rhc.min_share", r.min_share, "a share in [0, 1)");
        }
        let y = &self.synthetic;
        if y.avenues < 2 {
            return bad("synthetic.avenues", y.avenues, "at least 2 avenues");
        }
        if y.streets < 2 {
            return bad("synthetic.streets", y.streets, "at least 2 streets");
        }
        // The city extends about 20 km north and east of its corner.
        if !(y.origin_lat.is_finite() && y.origin_lat.abs() <= 80.0) {
            return bad(
                "synthetic.origin_lat",
                y.origin_lat,
                "a latitude in -80..=80 degrees",
            );
        }
        if !(y.origin_lon.is_finite() && y.origin_lon.abs() <= 180.0) {
            return bad(
                "synthetic.origin_lon",
                y.origin_lon,
                "a longitude in -180..=180 degrees",
            );
        }
        for (field, v) in [
            ("synthetic.avenue_spacing_m", y.avenue_spacing_m),
            ("synthetic.street_spacing_m", y.street_spacing_m),
            ("synthetic.local_speed_kmh", y.local_speed_kmh),
            ("synthetic.arterial_speed_kmh", y.arterial_speed_kmh),
            ("synthetic.median_trip_km", y.median_trip_km),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v, "a positive number");
            }
        }
        if y.arterial_every_avenues == 0 {
            return bad("synthetic.arterial_every_avenues", 0, "at least 1");
        }
        if y.arterial_every_streets == 0 {
            return bad("synthetic.arterial_every_streets", 0, "at least 1");
        }
        if !(y.weekday_requests.is_finite() && y.weekday_requests >= 0.0) {
            return bad(
                "synthetic.weekday_requests",
                y.weekday_requests,
                "a non-negative count",
            );
        }
        if !(0.0..=1.0).contains(&y.hotspot_share) {
            return bad(
                "synthetic.hotspot_share",
                y.hotspot_share,
                "a share in 0..=1",
            );
        }
        for (field, v) in [
            ("models.eta", &self.models.eta),
            ("models.demand", &self.models.demand),
            ("models.dqn", &self.models.dqn),
        ] {
            if v.trim().is_empty() {
                return bad(field, v, "`auto`, a built-in name or a checkpoint path");
            }
        }
        let q = &self.dqn;
        if q.action_cycle_min == 0 {
            return bad("dqn.action_cycle_min", 0, "at least 1 minute");
        }
        if let Some(m) = q.max_move_min
            && !(m > 0.0 && m.is_finite())
        {
            return bad("dqn.max_move_min", m, "a positive number of minutes");
        }
        if !(q.feature_constant > 0.0 && q.feature_constant.is_finite()) {
            return bad(
                "dqn.feature_constant",
                q.feature_constant,
                "a positive divisor",
            );
        }
        for (field, v) in [
            ("dqn.epsilon", q.epsilon),
            ("dqn.epsilon_start", q.epsilon_start),
            ("dqn.epsilon_end", q.epsilon_end),
            ("dqn.alpha_start", q.alpha_start),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, v, "a share in [0, 1]");
            }
        }
        if !(q.gamma_per_min > 0.0 && q.gamma_per_min <= 1.0) {
            return bad("dqn.gamma_per_min", q.gamma_per_min, "a discount in (0, 1]");
        }
        if !(q.learning_rate > 0.0 && q.learning_rate.is_finite()) {
            return bad("dqn.learning_rate", q.learning_rate, "a positive rate");
        }
        if q.batch_size == 0 || q.replay_capacity < q.batch_size {
            return bad(
                "dqn.replay_capacity",
                q.replay_capacity,
                "at least dqn.batch_size (> 0) transitions",
            );
        }
        if q.refresh_after_moves == 0 {
            return bad("dqn.refresh_after_moves", 0, "at least 1 (1: exact)");
        }
        if q.target_sync_steps == 0 {
            return bad("dqn.target_sync_steps", 0, "at least 1 step");
        }
        if self.output.timeseries_bin_min == 0
            || !(self.output.timeseries_bin_min as u64 * 60).is_multiple_of(s.step_s as u64)
        {
            return bad(
                "output.timeseries_bin_min",
                self.output.timeseries_bin_min,
                "a positive whole number of steps",
            );
        }
        let o = &self.output;
        if !(o.positions_every_s as u64).is_multiple_of(s.step_s as u64) {
            return bad(
                "output.positions_every_s",
                o.positions_every_s,
                "0 (off) or a whole number of sim.step_s",
            );
        }
        if let Some(&id) = o.positions_vehicles.iter().find(|&&v| v >= self.fleet.size) {
            return bad(
                "output.positions_vehicles",
                id,
                &format!("vehicle ids below fleet.size ({})", self.fleet.size),
            );
        }
        let mut ids = o.positions_vehicles.clone();
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return bad("output.positions_vehicles", w[0], "each vehicle id once");
        }
        crate::budget::check_synthetic(self)
    }
}
