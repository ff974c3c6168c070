//! The microscopic model of one driving direction: Poisson spawning, IDM car
//! following with gap clamping, MOBIL lane changes with merge cooperation, and
//! time stepping (coordinates as in [`super::road`]).

use super::presets::Preset;
use super::road::{idm, Class, Driver, LaneChange, Road, Vehicle};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, StandardNormal};
use std::cmp::Ordering;
use std::collections::VecDeque;
use std::f64::consts::PI;

/// Correlation time of the acceleration noise (s).
const NOISE_TAU: f64 = 2.0;
/// Time between two MOBIL decisions of one vehicle (s).
const DECISION_INTERVAL: f64 = 1.0;
/// Time between MOBIL decisions while in the ramp lane (s).
const RAMP_DECISION_INTERVAL: f64 = 0.3;
/// Arrivals waiting at one entry beyond this are dropped (demand above capacity).
const MAX_QUEUE: usize = 60;
/// Minimal net gap (m) a lane change or a spawn needs on either side.
const MIN_GAP: f64 = 1.0;
/// Fraction of the desired time headway a queued vehicle accepts at its entry.
const ENTRY_HEADWAY_FACTOR: f64 = 0.8;
/// Speed (m/s) from which a lane change runs at its full lateral rate.
const LANE_CHANGE_FULL_SPEED: f64 = 5.0;
/// Lateral rate of a lane change at standstill (keeps merges from deadlocking).
const LANE_CHANGE_MIN_RATE: f64 = 0.5;
/// Share of drivers who open gaps for merging ramp vehicles.
const YIELD_SHARE: f64 = 0.6;

/// An arrived vehicle waiting for a safe gap at its entry.
struct Pending {
    class: Class,
    length: f64,
    width: f64,
    driver: Driver,
    offset: f64,
}

/// One direction of traffic.
pub(crate) struct Traffic {
    /// Road geometry.
    pub road: Road,
    /// Vehicles currently on the road.
    pub vehicles: Vec<Vehicle>,
    /// Lane changes started so far.
    pub lane_changes: u64,
    p: Preset,
    rng: ChaCha8Rng,
    time: f64,
    step: u64,
    next_id: u32,
    queues: Vec<VecDeque<Pending>>,
    next_main_arrival: f64,
    next_ramp_arrival: f64,
    lists: Vec<Vec<usize>>,
}

impl Traffic {
    /// An empty road for preset `p`, driven by `rng`.
    pub(crate) fn new(p: &Preset, mut rng: ChaCha8Rng) -> Self {
        let road = Road {
            length: p.road_length,
            main_lanes: p.main_lanes,
            lane_width: p.lane_width,
            ramp: p.ramp.as_ref().map(|r| (r.start, r.end)),
            zone: p.zone.as_ref().map(|z| (z.start, z.end, z.speed)),
        };
        let lanes = usize::from(road.total_lanes());
        let next_main_arrival = rng.random::<f64>() * 2.0;
        let next_ramp_arrival = rng.random::<f64>() * 2.0;
        Traffic {
            road,
            vehicles: Vec::new(),
            lane_changes: 0,
            p: p.clone(),
            rng,
            time: 0.0,
            step: 0,
            next_id: 0,
            queues: (0..lanes).map(|_| VecDeque::new()).collect(),
            next_main_arrival,
            next_ramp_arrival,
            lists: vec![Vec::new(); lanes],
        }
    }

    /// Advances the simulation by one step of `dt`.
    pub(crate) fn step(&mut self) {
        let dt = self.p.dt;
        self.arrivals();
        self.build_lists();
        self.spawn();
        self.build_lists();
        self.advance(dt);
        let length = self.road.length;
        self.vehicles.retain(|v| v.s <= length);
        self.build_lists();
        self.time += dt;
        self.step += 1;
        self.decide_lane_changes();
    }

    /// Draws a new vehicle and its driver from the class distributions.
    fn draw_vehicle(&mut self) -> Pending {
        let p = &self.p;
        let u: f64 = self.rng.random();
        let class = if u < p.motorcycle_share {
            Class::Motorcycle
        } else if u < p.motorcycle_share + p.truck_share {
            Class::Truck
        } else {
            Class::Car
        };
        let (v0r, length, width, t_add, t_mul, a, b, s0) = match class {
            Class::Motorcycle => (
                p.motorcycle_v0,
                [2.0, 2.4],
                [0.7, 0.9],
                0.0,
                0.8,
                [1.8, 2.6],
                [2.0, 2.5],
                [1.0, 1.5],
            ),
            Class::Car => (
                p.car_v0,
                [4.0, 5.0],
                [1.7, 1.9],
                0.0,
                1.0,
                [1.0, 1.8],
                [1.5, 2.2],
                [1.5, 2.5],
            ),
            Class::Truck => (
                p.truck_v0,
                [10.0, 16.0],
                [2.4, 2.6],
                0.4,
                1.0,
                [0.5, 0.8],
                [1.0, 1.5],
                [2.5, 3.5],
            ),
        };
        let th = p.time_headway;
        let mut uni = |r: [f64; 2]| r[0] + (r[1] - r[0]) * self.rng.random::<f64>();
        let driver = Driver {
            v0: uni(v0r),
            t: uni(th) * t_mul + t_add,
            a: uni(a) * p.accel_scale,
            b: uni(b),
            s0: uni(s0),
            lc_duration: uni([3.0, 4.0]),
            yields: uni([0.0, 1.0]) < YIELD_SHARE,
        };
        let (length, width) = (uni(length), uni(width));
        let n: f64 = StandardNormal.sample(&mut self.rng);
        Pending {
            class,
            length,
            width,
            driver,
            offset: (0.12 * n).clamp(-0.3, 0.3),
        }
    }

    /// Poisson arrivals on the main road and the ramp, queued per entry lane.
    fn arrivals(&mut self) {
        let main_rate = self.p.demand_veh_h_lane * f64::from(self.p.main_lanes) / 3600.0;
        while main_rate > 0.0 && self.next_main_arrival <= self.time {
            let pending = self.draw_vehicle();
            let n = self.p.main_lanes;
            let lane = if self.p.trucks_keep_right && pending.class == Class::Truck {
                if n > 1 && self.rng.random::<f64>() < 0.2 {
                    n - 1
                } else {
                    n
                }
            } else {
                self.rng.random_range(1..=n)
            };
            self.enqueue(lane, pending);
            self.next_main_arrival +=
                Exp::new(main_rate).map_or(f64::INFINITY, |e| e.sample(&mut self.rng));
        }
        let ramp_rate = self
            .p
            .ramp
            .as_ref()
            .map_or(0.0, |r| r.demand_veh_h / 3600.0);
        while ramp_rate > 0.0 && self.next_ramp_arrival <= self.time {
            let pending = self.draw_vehicle();
            self.enqueue(self.p.main_lanes + 1, pending);
            self.next_ramp_arrival +=
                Exp::new(ramp_rate).map_or(f64::INFINITY, |e| e.sample(&mut self.rng));
        }
    }

    /// Queues `pending` at the entry of `lane` unless that queue is full.
    fn enqueue(&mut self, lane: u8, pending: Pending) {
        let queue = &mut self.queues[usize::from(lane - 1)];
        if queue.len() < MAX_QUEUE {
            queue.push_back(pending);
        }
    }

    /// Per lane, indices of the vehicles occupying it, sorted by `s` (then id).
    fn build_lists(&mut self) {
        for list in &mut self.lists {
            list.clear();
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            for lane in v.lanes().into_iter().flatten() {
                self.lists[usize::from(lane - 1)].push(i);
            }
        }
        let vehicles = &self.vehicles;
        for list in &mut self.lists {
            list.sort_unstable_by(|&a, &b| {
                let (va, vb) = (&vehicles[a], &vehicles[b]);
                va.s.partial_cmp(&vb.s)
                    .unwrap_or(Ordering::Equal)
                    .then(va.id.cmp(&vb.id))
            });
        }
    }

    /// Leader and follower of a vehicle at `s` in `lane`, ignoring vehicle `skip`.
    fn around(&self, lane: u8, s: f64, skip: usize) -> (Option<usize>, Option<usize>) {
        let list = &self.lists[usize::from(lane - 1)];
        let pos = list.partition_point(|&j| self.vehicles[j].s <= s);
        let leader = list[pos..].iter().copied().find(|&j| j != skip);
        let follower = list[..pos].iter().rev().copied().find(|&j| j != skip);
        (leader, follower)
    }

    /// IDM acceleration of vehicle `i` in `lane` behind `leader` (index), including
    /// the ramp end as a standing obstacle while `i`'s centre is in the ramp lane.
    fn accel_behind(&self, i: usize, leader: Option<usize>, lane: u8) -> f64 {
        let me = &self.vehicles[i];
        let v0 = me.driver.v0.min(self.road.speed_cap(me.s));
        let lead = leader.map(|l| {
            let lv = &self.vehicles[l];
            (lv.s - lv.length - me.s, lv.v)
        });
        let mut acc = idm(&me.driver, v0, me.v, lead);
        if let (Some(ramp_lane), Some((_, end))) = (self.road.ramp_lane(), self.road.ramp) {
            if lane == ramp_lane && self.road.lane_of(me.lat) == ramp_lane {
                acc = acc.min(idm(&me.driver, v0, me.v, Some((end - me.s, 0.0))));
            }
        }
        acc
    }

    /// Merge cooperation between the ramp lane and its neighbour: a ramp vehicle
    /// adapts to the nearest neighbour-lane vehicle ahead (so it can slot in behind
    /// it), and a yielding neighbour-lane driver opens a gap for the nearest ramp
    /// vehicle ahead. Never brakes harder than the driver's comfortable
    /// deceleration; unbounded when there is no one to cooperate with.
    fn merge_accel(&self, i: usize) -> f64 {
        let me = &self.vehicles[i];
        let (Some(ramp_lane), Some((start, end))) = (self.road.ramp_lane(), self.road.ramp) else {
            return f64::INFINITY;
        };
        if me.change.is_some() || me.s < start - 30.0 || me.s > end {
            return f64::INFINITY;
        }
        let other = if me.lane == ramp_lane {
            ramp_lane - 1
        } else if me.lane + 1 == ramp_lane && me.driver.yields {
            ramp_lane
        } else {
            return f64::INFINITY;
        };
        let list = &self.lists[usize::from(other - 1)];
        let pos = list.partition_point(|&j| self.vehicles[j].s - self.vehicles[j].length <= me.s);
        match list.get(pos) {
            Some(&j) if self.vehicles[j].change.is_none() => {
                self.accel_behind(i, Some(j), other).max(-me.driver.b)
            }
            _ => f64::INFINITY,
        }
    }

    /// Spawns the head of every entry queue whose entry gap is safe.
    fn spawn(&mut self) {
        for lane in 1..=self.road.total_lanes() {
            let Some(head) = self.queues[usize::from(lane - 1)].front() else {
                continue;
            };
            let is_ramp = Some(lane) == self.road.ramp_lane();
            let entry = if is_ramp {
                self.road.ramp.map_or(0.0, |r| r.0)
            } else {
                0.0
            };
            let list = &self.lists[usize::from(lane - 1)];
            let pos = list.partition_point(|&j| self.vehicles[j].s < entry);
            let leader = list.get(pos).map(|&j| &self.vehicles[j]);
            if list[..pos]
                .iter()
                .any(|&j| self.vehicles[j].s > entry - head.length - MIN_GAP)
            {
                continue;
            }
            let d = head.driver;
            let cap = d.v0.min(self.road.speed_cap(entry)) * if is_ramp { 0.8 } else { 1.0 };
            let v = match leader {
                Some(l) => {
                    // Wait until the gap is (almost) the equilibrium gap for the
                    // leader's speed, as queued drivers at an entry do, then enter
                    // as fast as IDM allows without braking harder than comfortable.
                    let gap = l.s - l.length - entry;
                    if gap < d.s0 + MIN_GAP + ENTRY_HEADWAY_FACTOR * d.t * cap.min(l.v) {
                        continue;
                    }
                    let comfortable = |v: f64| idm(&d, cap, v, Some((gap, l.v))) >= -d.b;
                    let (mut lo, mut hi) = (0.0, cap);
                    if comfortable(hi) {
                        lo = hi;
                    }
                    for _ in 0..20 {
                        let mid = 0.5 * (lo + hi);
                        if comfortable(mid) {
                            lo = mid;
                        } else {
                            hi = mid;
                        }
                    }
                    lo
                }
                None => cap,
            };
            let Some(head) = self.queues[usize::from(lane - 1)].pop_front() else {
                continue;
            };
            let lat = self.road.centre(lane) + head.offset;
            let phase: f64 = self.rng.random();
            self.vehicles.push(Vehicle {
                id: self.next_id,
                spawn_step: self.step,
                class: head.class,
                length: head.length,
                width: head.width,
                s: entry,
                v,
                a: 0.0,
                lat,
                lat_v: 0.0,
                lat_a: 0.0,
                lane,
                change: None,
                driver: head.driver,
                noise: 0.0,
                offset: head.offset,
                next_decision: self.time + phase * DECISION_INTERVAL,
            });
            self.next_id += 1;
        }
    }

    /// IDM accelerations, ballistic update, gap clamping and lateral motion.
    fn advance(&mut self, dt: f64) {
        let n = self.vehicles.len();
        let mut leaders = Vec::with_capacity(n);
        let mut accs = Vec::with_capacity(n);
        let decay = (-dt / NOISE_TAU).exp();
        let kick = self.p.accel_noise * (1.0 - decay * decay).sqrt();
        for i in 0..n {
            let me = &self.vehicles[i];
            let mut acc = f64::INFINITY;
            let mut lead = [None; 2];
            for (k, lane) in me.lanes().into_iter().enumerate() {
                if let Some(lane) = lane {
                    let (l, _) = self.around(lane, me.s, i);
                    lead[k] = l;
                    acc = acc.min(self.accel_behind(i, l, lane));
                }
            }
            acc = acc.min(self.merge_accel(i));
            leaders.push(lead);
            let z: f64 = StandardNormal.sample(&mut self.rng);
            let me = &mut self.vehicles[i];
            me.noise = me.noise * decay + kick * z;
            accs.push(acc + me.noise * (me.v / 5.0).min(1.0));
        }
        let old: Vec<(f64, f64)> = self.vehicles.iter().map(|v| (v.s, v.v)).collect();
        for (me, acc) in self.vehicles.iter_mut().zip(&accs) {
            let v_new = me.v + acc * dt;
            if v_new < 0.0 {
                me.s += if *acc < 0.0 {
                    -me.v * me.v / (2.0 * acc)
                } else {
                    0.0
                };
                me.a = -me.v / dt;
                me.v = 0.0;
            } else {
                me.s += me.v * dt + 0.5 * acc * dt * dt;
                me.a = *acc;
                me.v = v_new;
            }
        }
        self.clamp_gaps(&leaders, &old, dt);
        self.move_laterally(dt);
    }

    /// Keeps every net gap ≥ 0 (and ramp vehicles behind the ramp end), processing
    /// vehicles by descending position before the step so leaders come first.
    fn clamp_gaps(&mut self, leaders: &[[Option<usize>; 2]], old: &[(f64, f64)], dt: f64) {
        let mut order: Vec<usize> = (0..self.vehicles.len()).collect();
        order.sort_unstable_by(|&a, &b| {
            old[b]
                .0
                .partial_cmp(&old[a].0)
                .unwrap_or(Ordering::Equal)
                .then(a.cmp(&b))
        });
        let ramp = self.road.ramp_lane().zip(self.road.ramp);
        for &i in &order {
            // (position limit, speed of what sets it)
            let mut limit = (f64::INFINITY, 0.0);
            for l in leaders[i].into_iter().flatten() {
                let lv = &self.vehicles[l];
                if lv.s - lv.length < limit.0 {
                    limit = (lv.s - lv.length, lv.v);
                }
            }
            if let Some((lane, (_, end))) = ramp {
                if self.road.lane_of(self.vehicles[i].lat) == lane && end < limit.0 {
                    limit = (end, 0.0);
                }
            }
            let me = &mut self.vehicles[i];
            if me.s > limit.0 {
                me.s = limit.0;
                me.v = me.v.min(limit.1);
                me.a = (me.v - old[i].1) / dt;
            }
        }
    }

    /// Progresses lane changes along a cosine lateral profile, slowed down below
    /// `LANE_CHANGE_FULL_SPEED` (to `LANE_CHANGE_MIN_RATE` at standstill) so slow
    /// vehicles do not move sideways unrealistically fast.
    fn move_laterally(&mut self, dt: f64) {
        for me in &mut self.vehicles {
            let Some(mut ch) = me.change else {
                continue;
            };
            let rate = (me.v / LANE_CHANGE_FULL_SPEED).clamp(LANE_CHANGE_MIN_RATE, 1.0);
            ch.elapsed += dt * rate;
            let dur = me.driver.lc_duration;
            let delta = ch.to_lat - ch.from_lat;
            if ch.elapsed >= dur {
                me.lat = ch.to_lat;
                me.lat_v = 0.0;
                me.lat_a = 0.0;
                me.change = None;
            } else {
                let phase = PI * ch.elapsed / dur;
                me.lat = ch.from_lat + delta * (1.0 - phase.cos()) / 2.0;
                me.lat_v = rate * delta * PI / (2.0 * dur) * phase.sin();
                me.lat_a = rate * rate * delta * PI * PI / (2.0 * dur * dur) * phase.cos();
                me.change = Some(ch);
            }
        }
    }

    /// MOBIL decisions of every vehicle whose decision time has come.
    fn decide_lane_changes(&mut self) {
        for i in 0..self.vehicles.len() {
            let me = &self.vehicles[i];
            if me.change.is_some() || me.next_decision > self.time {
                continue;
            }
            let in_ramp = Some(me.lane) == self.road.ramp_lane();
            let interval = if in_ramp {
                RAMP_DECISION_INTERVAL
            } else {
                DECISION_INTERVAL
            };
            self.vehicles[i].next_decision += interval;
            if let Some(target) = self.best_lane_change(i) {
                let road = &self.road;
                let me = &mut self.vehicles[i];
                me.change = Some(LaneChange {
                    from_lane: me.lane,
                    from_lat: me.lat,
                    to_lat: road.centre(target) + me.offset,
                    elapsed: 0.0,
                });
                me.lane = target;
                self.lane_changes += 1;
                self.build_lists();
            }
        }
    }

    /// The adjacent lane MOBIL prefers for vehicle `i`, if any beats staying.
    fn best_lane_change(&self, i: usize) -> Option<u8> {
        let me = &self.vehicles[i];
        let cur = me.lane;
        let ramp_lane = self.road.ramp_lane();
        let in_ramp = Some(cur) == ramp_lane;
        let (lead_c, foll_c) = self.around(cur, me.s, i);
        let a_cur = self.accel_behind(i, lead_c, cur);
        let old_follower_gain = foll_c.map_or(0.0, |f| {
            self.accel_behind(f, lead_c, cur) - self.accel_behind(f, Some(i), cur)
        });
        let truck = me.class == Class::Truck;
        let mut best: Option<(f64, u8)> = None;
        for target in [cur.wrapping_sub(1), cur + 1] {
            if target == 0 || target > self.road.main_lanes {
                continue;
            }
            if truck && self.p.trucks_keep_right && target == 1 && self.road.main_lanes >= 3 {
                continue;
            }
            let (lead_t, foll_t) = self.around(target, me.s, i);
            if let Some(l) = lead_t {
                let lv = &self.vehicles[l];
                if lv.s - lv.length - me.s < MIN_GAP {
                    continue;
                }
            }
            let mut new_follower_gain = 0.0;
            if let Some(f) = foll_t {
                if me.s - me.length - self.vehicles[f].s < MIN_GAP {
                    continue;
                }
                let behind_me = self.accel_behind(f, Some(i), target);
                if behind_me < -self.p.b_safe {
                    continue;
                }
                new_follower_gain = behind_me - self.accel_behind(f, lead_t, target);
            }
            let a_new = self.accel_behind(i, lead_t, target);
            if a_new < -self.p.b_safe {
                continue;
            }
            let mut incentive =
                a_new - a_cur + self.p.politeness * (new_follower_gain + old_follower_gain);
            let bias = self.p.keep_right_bias * if truck { 3.0 } else { 1.0 };
            incentive += if target > cur { bias } else { -bias };
            if in_ramp {
                incentive += self.p.mandatory_bias;
            }
            if incentive > self.p.threshold && best.is_none_or(|(b, _)| incentive > b) {
                best = Some((incentive, target));
            }
        }
        best.map(|(_, lane)| lane)
    }
}
