//! Simulated time.
//!
//! Time is kept in whole seconds since the run's start (`i64`), so that adding durations
//! never accumulates floating-point error and two runs agree to the second. Calendar
//! questions (day of week, hour of day: features of every learned model and of the
//! historical demand) go through the start date-time.

use bevy_ecs::prelude::*;
use chrono::{Datelike, Duration, NaiveDateTime, Timelike};

/// Seconds since the start of the run.
pub type SimSeconds = i64;

/// The fixed-step clock, a resource.
#[derive(Resource, Debug, Clone)]
pub struct SimClock {
    /// Local date-time of second 0.
    pub start: NaiveDateTime,
    /// Start of the current tick, seconds since `start`.
    pub now: SimSeconds,
    /// Step Δt in seconds.
    pub dt: SimSeconds,
    /// Number of the current tick (0-based).
    pub tick: u64,
    /// End of the run, seconds since `start`.
    pub end: SimSeconds,
    /// End of the warm-up: metrics count from here.
    pub warmup_end: SimSeconds,
}

impl SimClock {
    /// A clock at tick 0.
    pub fn new(start: NaiveDateTime, dt: SimSeconds, end: SimSeconds, warmup: SimSeconds) -> Self {
        assert!(
            dt > 0 && end > 0,
            "clock needs dt > 0 and end > 0, got dt={dt} end={end}"
        );
        SimClock {
            start,
            now: 0,
            dt,
            tick: 0,
            end,
            warmup_end: warmup,
        }
    }

    /// End of the current tick (exclusive).
    pub fn tick_end(&self) -> SimSeconds {
        self.now + self.dt
    }

    /// Number of ticks in the run.
    pub fn total_ticks(&self) -> u64 {
        ((self.end + self.dt - 1) / self.dt) as u64
    }

    /// Whether the run is over.
    pub fn finished(&self) -> bool {
        self.now >= self.end
    }

    /// Whether `t` lies in the measured window (after warm-up, before the end).
    pub fn in_window(&self, t: SimSeconds) -> bool {
        t >= self.warmup_end && t < self.end
    }

    /// Whether the warm-up is over at the start of this tick.
    pub fn warmed_up(&self) -> bool {
        self.now >= self.warmup_end
    }

    /// Moves to the next tick.
    pub fn advance(&mut self) {
        self.now += self.dt;
        self.tick += 1;
    }

    /// Local date-time of a simulation second.
    pub fn datetime(&self, t: SimSeconds) -> NaiveDateTime {
        self.start + Duration::seconds(t)
    }

    /// Calendar features of a simulation second.
    pub fn calendar(&self, t: SimSeconds) -> Calendar {
        Calendar::after(self.start, t)
    }
}

/// Day-of-week and time-of-day of an instant, the calendar features the models use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calendar {
    /// 0 = Monday .. 6 = Sunday.
    pub weekday: u32,
    /// Hours since midnight, fractional.
    pub hour: f32,
}

impl Calendar {
    /// Features of a date-time.
    pub fn of(dt: NaiveDateTime) -> Self {
        Calendar {
            weekday: dt.weekday().num_days_from_monday(),
            hour: dt.hour() as f32 + dt.minute() as f32 / 60.0 + dt.second() as f32 / 3600.0,
        }
    }

    /// [`Calendar::of`]`(start + t seconds)`, the same values by integer arithmetic on the
    /// second of the day (chrono's date arithmetic was a tenth of generating a synthetic
    /// trip). A `start` with a fractional second (or a leap second) goes through chrono.
    pub fn after(start: NaiveDateTime, t: SimSeconds) -> Self {
        if start.nanosecond() != 0 {
            return Calendar::of(start + Duration::seconds(t));
        }
        let s = start.num_seconds_from_midnight() as i64 + t;
        let (day, second) = (s.div_euclid(86_400), s.rem_euclid(86_400));
        let weekday = (start.weekday().num_days_from_monday() as i64 + day).rem_euclid(7) as u32;
        let (h, m, sec) = (second / 3600, second % 3600 / 60, second % 60);
        Calendar {
            weekday,
            hour: h as f32 + m as f32 / 60.0 + sec as f32 / 3600.0,
        }
    }

    /// Hour of the week, 0..168.
    pub fn hour_of_week(&self) -> usize {
        (self.weekday as usize * 24 + self.hour as usize).min(167)
    }

    /// sin and cos of the day of week (period 7 days) and of the hour (period 24 h).
    pub fn cyclic(&self) -> [f32; 4] {
        use std::f32::consts::TAU;
        let d = TAU * self.weekday as f32 / 7.0;
        let h = TAU * self.hour / 24.0;
        [d.sin(), d.cos(), h.sin(), h.cos()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calendar_after_is_chronos_calendar_to_the_bit() {
        for start in [
            "2016-06-06T04:00:00",
            "2016-02-28T23:59:59",
            "2015-12-31T00:00:01",
        ] {
            let start = NaiveDateTime::parse_from_str(start, "%Y-%m-%dT%H:%M:%S").unwrap();
            // Eight days back (a synthetic history) to two days ahead, every 7 s and at
            // midnights.
            for t in (-8 * 86_400..2 * 86_400)
                .step_by(7)
                .chain([-86_400, 0, 86_400, 86_399])
            {
                let (fast, slow) = (
                    Calendar::after(start, t),
                    Calendar::of(start + Duration::seconds(t)),
                );
                assert_eq!(fast.weekday, slow.weekday, "{start} + {t} s");
                assert_eq!(fast.hour.to_bits(), slow.hour.to_bits(), "{start} + {t} s");
            }
        }
        let odd =
            NaiveDateTime::parse_from_str("2016-06-06T04:00:00.5", "%Y-%m-%dT%H:%M:%S%.f").unwrap();
        assert_eq!(
            Calendar::after(odd, 3600),
            Calendar::of(odd + Duration::seconds(3600))
        );
    }

    #[test]
    fn calendar_of_the_papers_monday() {
        let start =
            NaiveDateTime::parse_from_str("2016-06-06T04:00:00", "%Y-%m-%dT%H:%M:%S").unwrap();
        let clock = SimClock::new(start, 60, 86_400, 1800);
        let c = clock.calendar(90 * 60);
        assert_eq!(c.weekday, 0);
        assert!((c.hour - 5.5).abs() < 1e-6);
        assert_eq!(clock.calendar(86_400 - 1).weekday, 1);
        assert_eq!(clock.total_ticks(), 1440);
        assert!(!clock.in_window(1799) && clock.in_window(1800));
    }
}
