//! The built-in presets: five road sites that differ the way the real recording
//! sites of NGSIM US-101, NGSIM I-80, highD, and INTERACTION differ (geometry,
//! demand, speed level, vehicle mix, driving rules and output format).

use serde::Serialize;

/// Raw dataset format a preset writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum Format {
    /// NGSIM classic whitespace-separated text, 10 Hz, feet.
    Ngsim,
    /// highD `01_tracks.csv` + metadata files, 25 Hz, metres.
    Highd,
    /// INTERACTION `vehicle_tracks_000.csv`, 10 Hz, metres in a rotated map frame.
    Interaction,
}

impl Format {
    /// The format's name as reported in [`super::SimulationOutput::format`].
    pub(crate) fn name(self) -> &'static str {
        match self {
            Format::Ngsim => "ngsim",
            Format::Highd => "highd",
            Format::Interaction => "interaction",
        }
    }
}

/// An extra right-most lane (on-ramp / acceleration lane) that exists only over
/// `[start, end]`; vehicles entering there must merge left before `end`.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Ramp {
    /// Where the lane begins and its vehicles enter (m).
    pub start: f64,
    /// Where the lane ends (m); a standing obstacle for vehicles still in it.
    pub end: f64,
    /// Arrival rate into the lane (veh/h).
    pub demand_veh_h: f64,
}

/// A speed-limit zone (bottleneck) where every driver's desired speed is capped.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Zone {
    /// Start of the zone (m).
    pub start: f64,
    /// End of the zone (m).
    pub end: f64,
    /// Desired-speed cap inside the zone (m/s).
    pub speed: f64,
}

/// All parameters of one preset (written to `simulation.json`).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Preset {
    /// Preset name (one of [`super::PRESETS`]).
    pub name: &'static str,
    /// What real site the preset imitates.
    pub description: &'static str,
    /// Output format.
    pub format: Format,
    /// Simulation step = output period (s).
    pub dt: f64,
    /// Unrecorded warm-up that fills the road (s).
    pub warmup_s: f64,
    /// Road length (m).
    pub road_length: f64,
    /// Number of main lanes (lane 1 = left-most).
    pub main_lanes: u8,
    /// Lane width (m).
    pub lane_width: f64,
    /// Driving directions simulated as independent roads (1 or 2).
    pub directions: u8,
    /// Optional on-ramp lane to the right of the main lanes.
    pub ramp: Option<Ramp>,
    /// Optional downstream bottleneck.
    pub zone: Option<Zone>,
    /// Main-road demand (veh/h/lane).
    pub demand_veh_h_lane: f64,
    /// Share of trucks among arrivals.
    pub truck_share: f64,
    /// Share of motorcycles among arrivals.
    pub motorcycle_share: f64,
    /// Desired speed range of cars (m/s).
    pub car_v0: [f64; 2],
    /// Desired speed range of trucks (m/s).
    pub truck_v0: [f64; 2],
    /// Desired speed range of motorcycles (m/s).
    pub motorcycle_v0: [f64; 2],
    /// Desired time-headway range of cars (s); trucks add 0.4 s, motorcycles use 80 %.
    pub time_headway: [f64; 2],
    /// MOBIL politeness factor.
    pub politeness: f64,
    /// MOBIL switching threshold (m/s²).
    pub threshold: f64,
    /// MOBIL safe deceleration limit for the new follower (m/s²).
    pub b_safe: f64,
    /// Asymmetric keep-right bias (m/s²; 0 = symmetric US rules); trucks use 3×.
    pub keep_right_bias: f64,
    /// Incentive bonus for leaving the ramp lane (m/s²).
    pub mandatory_bias: f64,
    /// Trucks enter in the right lanes and never use lane 1 (European rule).
    pub trucks_keep_right: bool,
    /// Standard deviation of the acceleration noise (m/s²).
    pub accel_noise: f64,
    /// Factor on every class's maximal acceleration (sluggish drivers make waves).
    pub accel_scale: f64,
}

/// The `us-dense` preset: NGSIM US-101 like.
fn us_dense() -> Preset {
    Preset {
        name: "us-dense",
        description: "dense 5-lane US freeway with an auxiliary on-ramp lane (NGSIM US-101 like)",
        format: Format::Ngsim,
        dt: 0.1,
        warmup_s: 150.0,
        road_length: 640.0,
        main_lanes: 5,
        lane_width: 3.7,
        directions: 1,
        ramp: Some(Ramp {
            start: 0.0,
            end: 300.0,
            demand_veh_h: 500.0,
        }),
        zone: Some(Zone {
            start: 520.0,
            end: 640.0,
            speed: 14.0,
        }),
        demand_veh_h_lane: 1300.0,
        truck_share: 0.02,
        motorcycle_share: 0.01,
        car_v0: [18.0, 26.0],
        truck_v0: [17.0, 22.0],
        motorcycle_v0: [22.0, 28.0],
        time_headway: [1.0, 1.6],
        politeness: 0.3,
        threshold: 0.15,
        b_safe: 2.0,
        keep_right_bias: 0.0,
        mandatory_bias: 6.0,
        trucks_keep_right: false,
        accel_noise: 0.15,
        accel_scale: 1.0,
    }
}

/// The `us-congested` preset: NGSIM I-80 like.
fn us_congested() -> Preset {
    Preset {
        name: "us-congested",
        description: "congested 6-lane US freeway with on-ramp merge, bottleneck and stop-and-go waves (NGSIM I-80 like)",
        format: Format::Ngsim,
        dt: 0.1,
        warmup_s: 240.0,
        road_length: 500.0,
        main_lanes: 6,
        lane_width: 3.7,
        directions: 1,
        ramp: Some(Ramp {
            start: 150.0,
            end: 300.0,
            demand_veh_h: 500.0,
        }),
        zone: Some(Zone {
            start: 380.0,
            end: 500.0,
            speed: 7.0,
        }),
        demand_veh_h_lane: 2100.0,
        truck_share: 0.03,
        motorcycle_share: 0.01,
        car_v0: [15.0, 22.0],
        truck_v0: [14.0, 18.0],
        motorcycle_v0: [18.0, 24.0],
        time_headway: [1.2, 1.8],
        politeness: 0.3,
        threshold: 0.15,
        b_safe: 3.0,
        keep_right_bias: 0.0,
        mandatory_bias: 6.0,
        trucks_keep_right: false,
        accel_noise: 0.25,
        accel_scale: 0.6,
    }
}

/// The `autobahn` preset: highD like.
fn autobahn() -> Preset {
    Preset {
        name: "autobahn",
        description: "German autobahn, 3 + 3 lanes in two directions, 20 % trucks, keep-right rule (highD like)",
        format: Format::Highd,
        dt: 0.04,
        warmup_s: 60.0,
        road_length: 420.0,
        main_lanes: 3,
        lane_width: 3.7,
        directions: 2,
        ramp: None,
        zone: None,
        demand_veh_h_lane: 1200.0,
        truck_share: 0.2,
        motorcycle_share: 0.005,
        car_v0: [30.0, 42.0],
        truck_v0: [23.0, 25.0],
        motorcycle_v0: [30.0, 40.0],
        time_headway: [0.9, 1.5],
        politeness: 0.2,
        threshold: 0.3,
        b_safe: 3.0,
        keep_right_bias: 0.3,
        mandatory_bias: 0.0,
        trucks_keep_right: true,
        accel_noise: 0.1,
        accel_scale: 1.0,
    }
}

/// The `urban-merge` preset: INTERACTION DR_CHN_Merging_ZS like.
fn urban_merge() -> Preset {
    Preset {
        name: "urban-merge",
        description:
            "urban 2-lane road with a merging lane that ends (INTERACTION DR_CHN_Merging_ZS like)",
        format: Format::Interaction,
        dt: 0.1,
        warmup_s: 60.0,
        road_length: 200.0,
        main_lanes: 2,
        lane_width: 3.5,
        directions: 1,
        ramp: Some(Ramp {
            start: 0.0,
            end: 130.0,
            demand_veh_h: 450.0,
        }),
        zone: None,
        demand_veh_h_lane: 700.0,
        truck_share: 0.03,
        motorcycle_share: 0.0,
        car_v0: [10.0, 14.0],
        truck_v0: [9.0, 11.0],
        motorcycle_v0: [11.0, 14.0],
        time_headway: [1.0, 1.6],
        politeness: 0.2,
        threshold: 0.1,
        b_safe: 3.5,
        keep_right_bias: 0.0,
        mandatory_bias: 6.0,
        trucks_keep_right: false,
        accel_noise: 0.15,
        accel_scale: 1.0,
    }
}

/// The `us-dense-late` preset: `us-dense` later in the day.
fn us_dense_late() -> Preset {
    Preset {
        name: "us-dense-late",
        description: "the us-dense site at another time of day: ~20 % lower demand, higher speeds, more trucks",
        demand_veh_h_lane: 1050.0,
        ramp: Some(Ramp {
            start: 0.0,
            end: 300.0,
            demand_veh_h: 380.0,
        }),
        zone: Some(Zone {
            start: 520.0,
            end: 640.0,
            speed: 20.0,
        }),
        truck_share: 0.05,
        motorcycle_share: 0.005,
        car_v0: [22.0, 30.0],
        truck_v0: [18.0, 23.0],
        ..us_dense()
    }
}

/// The preset called `name`, if it exists.
pub(crate) fn preset(name: &str) -> Option<Preset> {
    match name {
        "us-dense" => Some(us_dense()),
        "us-congested" => Some(us_congested()),
        "autobahn" => Some(autobahn()),
        "urban-merge" => Some(urban_merge()),
        "us-dense-late" => Some(us_dense_late()),
        _ => None,
    }
}
