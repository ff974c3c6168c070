//! Road geometry, vehicle classes, per-driver parameters and the IDM law.
//!
//! Coordinates: `s` is the longitudinal position of the front bumper (m), lanes are
//! numbered 1 (left-most) … n, and `lat` is the distance of the vehicle centre from
//! the left road edge (m, growing to the right).

/// Hardest deceleration IDM may command (m/s²).
const MAX_DECEL: f64 = 9.0;
/// Deceleration drivers plan with when approaching a speed-limit zone (m/s²).
const ZONE_APPROACH_DECEL: f64 = 1.0;

/// Vehicle class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Class {
    /// Motorcycle (~2.2 m × 0.8 m).
    Motorcycle,
    /// Passenger car (4–5 m × 1.8 m).
    Car,
    /// Truck (10–16 m × 2.5 m).
    Truck,
}

impl Class {
    /// NGSIM `v_Class` code.
    pub(crate) fn ngsim_code(self) -> u8 {
        match self {
            Class::Motorcycle => 1,
            Class::Car => 2,
            Class::Truck => 3,
        }
    }
}

/// Per-driver IDM parameters.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Driver {
    /// Desired speed (m/s).
    pub(crate) v0: f64,
    /// Desired time headway (s).
    pub(crate) t: f64,
    /// Maximal acceleration (m/s²).
    pub(crate) a: f64,
    /// Comfortable deceleration (m/s²).
    pub(crate) b: f64,
    /// Standstill gap (m).
    pub(crate) s0: f64,
    /// Duration of a lane change (s).
    pub(crate) lc_duration: f64,
    /// Whether the driver opens gaps for vehicles merging from the ramp.
    pub(crate) yields: bool,
}

/// A lane change in progress.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneChange {
    /// Lane the vehicle is leaving.
    pub(crate) from_lane: u8,
    /// Lateral position at the start of the change (m).
    pub(crate) from_lat: f64,
    /// Lateral position at its end (m).
    pub(crate) to_lat: f64,
    /// Progress of the change, in seconds at full lateral rate.
    pub(crate) elapsed: f64,
}

/// One vehicle on the road.
#[derive(Debug, Clone)]
pub(crate) struct Vehicle {
    /// Internal id, counting spawns from 0.
    pub id: u32,
    /// Simulation step in which the vehicle entered.
    pub spawn_step: u64,
    /// Vehicle class.
    pub class: Class,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// Front-bumper position (m).
    pub s: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Acceleration realised in the last step (m/s²).
    pub a: f64,
    /// Centre distance from the left road edge (m).
    pub lat: f64,
    /// Lateral velocity (m/s, positive to the right).
    pub lat_v: f64,
    /// Lateral acceleration (m/s², positive to the right).
    pub lat_a: f64,
    /// Lane the vehicle is in or changing into.
    pub(crate) lane: u8,
    /// The lane change in progress, if any.
    pub(crate) change: Option<LaneChange>,
    /// IDM / behaviour parameters.
    pub(crate) driver: Driver,
    /// Current value of the correlated acceleration noise (m/s²).
    pub(crate) noise: f64,
    /// Preferred lateral offset from the lane centre (m).
    pub(crate) offset: f64,
    /// Simulation time of the next MOBIL decision (s).
    pub(crate) next_decision: f64,
}

impl Vehicle {
    /// Lanes the vehicle occupies (both lanes during a lane change).
    pub(crate) fn lanes(&self) -> [Option<u8>; 2] {
        [Some(self.lane), self.change.map(|c| c.from_lane)]
    }
}

/// Road geometry of one direction.
#[derive(Debug, Clone)]
pub(crate) struct Road {
    /// Length (m).
    pub length: f64,
    /// Number of main lanes.
    pub main_lanes: u8,
    /// Lane width (m).
    pub lane_width: f64,
    /// Start and end of the ramp lane (lane `main_lanes + 1`).
    pub ramp: Option<(f64, f64)>,
    /// Speed-limit zone: start, end (m) and desired-speed cap (m/s).
    pub(crate) zone: Option<(f64, f64, f64)>,
}

impl Road {
    /// Number of lanes including the ramp lane.
    pub(crate) fn total_lanes(&self) -> u8 {
        self.main_lanes + u8::from(self.ramp.is_some())
    }

    /// Id of the ramp lane, if any.
    pub(crate) fn ramp_lane(&self) -> Option<u8> {
        self.ramp.map(|_| self.main_lanes + 1)
    }

    /// The lane containing lateral position `lat`.
    pub(crate) fn lane_of(&self, lat: f64) -> u8 {
        let lane = (lat / self.lane_width).floor() + 1.0;
        lane.clamp(1.0, f64::from(self.total_lanes())) as u8
    }

    /// Lateral position of the centre of `lane`.
    pub(crate) fn centre(&self, lane: u8) -> f64 {
        (f64::from(lane) - 0.5) * self.lane_width
    }

    /// Desired-speed cap at `s` (the zone, approached with a comfortable deceleration).
    pub(crate) fn speed_cap(&self, s: f64) -> f64 {
        match self.zone {
            Some((start, _, speed)) if s < start => {
                (speed * speed + 2.0 * ZONE_APPROACH_DECEL * (start - s)).sqrt()
            }
            Some((_, end_, speed)) if s <= end_ => speed,
            _ => f64::INFINITY,
        }
    }
}

/// IDM acceleration with desired speed `v0` behind a leader at net `gap` driving `vl`.
pub(crate) fn idm(d: &Driver, v0: f64, v: f64, lead: Option<(f64, f64)>) -> f64 {
    let free = 1.0 - (v / v0.max(0.1)).powi(4);
    let interaction = lead.map_or(0.0, |(gap, vl)| {
        let s_star = d.s0 + (v * d.t + v * (v - vl) / (2.0 * (d.a * d.b).sqrt())).max(0.0);
        (s_star / gap.max(0.05)).powi(2)
    });
    (d.a * (free - interaction)).max(-MAX_DECEL)
}
