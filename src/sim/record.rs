//! Recording: per-frame snapshots of every vehicle on the road, with its
//! neighbours in the lane it is reported in (the lane containing its centre),
//! collected into per-vehicle tracks with dataset-style ids.

use super::road::{Class, Vehicle};
use super::traffic::Traffic;

/// First side slot of the left lane: preceding, alongside, following follow in order.
const LEFT: usize = 0;
/// First side slot of the right lane: preceding, alongside, following follow in order.
const RIGHT: usize = 3;

/// State of one vehicle in one recorded frame.
#[derive(Debug, Clone)]
pub(crate) struct Sample {
    /// Frame number, from 1.
    pub frame: u32,
    /// Front-bumper position (m).
    pub s: f64,
    /// Centre distance from the left road edge (m).
    pub lat: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Longitudinal acceleration (m/s²).
    pub a: f64,
    /// Lateral velocity (m/s, positive to the right).
    pub lat_v: f64,
    /// Lateral acceleration (m/s², positive to the right).
    pub lat_a: f64,
    /// Reported lane (1 = left-most).
    pub lane: u8,
    /// Leader id in the same lane (0 = none).
    pub leader: u32,
    /// Follower id in the same lane (0 = none).
    pub follower: u32,
    /// Front-to-front distance to the leader (m, 0 = none).
    pub headway: f64,
    /// Net gap to the leader's rear (m, 0 = none).
    pub gap: f64,
    /// Leader speed (m/s, 0 = none).
    pub leader_v: f64,
    /// Side-lane neighbour ids (0 = none), in highD column order:
    /// left preceding, alongside, following, then right preceding, alongside, following.
    pub side: [u32; 6],
}

/// The recorded track of one vehicle.
#[derive(Debug, Clone)]
pub(crate) struct Track {
    /// Dataset id (from 1, in entry order over all directions).
    pub id: u32,
    /// Driving direction index (0-based).
    pub direction: usize,
    /// Vehicle class.
    pub class: Class,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// Recorded frames, ascending and contiguous.
    pub samples: Vec<Sample>,
    internal: u32,
    spawn_step: u64,
}

/// Collects snapshots of every direction into tracks.
pub(crate) struct Recorder {
    tracks: Vec<Track>,
    /// Per direction: internal id → track index + 1 (0 = not recorded yet).
    index: Vec<Vec<u32>>,
}

impl Recorder {
    /// A recorder for `directions` independent roads.
    pub(crate) fn new(directions: usize) -> Self {
        Recorder {
            tracks: Vec::new(),
            index: vec![Vec::new(); directions],
        }
    }

    /// Records every vehicle of `traffic` (direction `dir`) as frame `frame`.
    /// Neighbour ids are stored as internal id + 1 until [`Recorder::finish`].
    pub(crate) fn record(&mut self, dir: usize, frame: u32, traffic: &Traffic) {
        let road = &traffic.road;
        let vehicles = &traffic.vehicles;
        let lanes: Vec<u8> = vehicles.iter().map(|v| road.lane_of(v.lat)).collect();
        let mut lists: Vec<Vec<usize>> = vec![Vec::new(); usize::from(road.total_lanes()) + 2];
        for (i, &lane) in lanes.iter().enumerate() {
            lists[usize::from(lane)].push(i);
        }
        for list in &mut lists {
            list.sort_unstable_by(|&a, &b| {
                vehicles[a]
                    .s
                    .total_cmp(&vehicles[b].s)
                    .then(vehicles[a].id.cmp(&vehicles[b].id))
            });
        }
        let tag = |j: usize| vehicles[j].id + 1;
        for list in &lists {
            for (k, &i) in list.iter().enumerate() {
                let me = &vehicles[i];
                let lane = usize::from(lanes[i]);
                let lead = list.get(k + 1).map(|&j| &vehicles[j]);
                let mut side = [0; 6];
                for (base, side_lane) in [(LEFT, lane - 1), (RIGHT, lane + 1)] {
                    let others = &lists[side_lane];
                    let ahead =
                        others.partition_point(|&j| vehicles[j].s - vehicles[j].length <= me.s);
                    let behind = others.partition_point(|&j| vehicles[j].s < me.s - me.length);
                    side[base] = others.get(ahead).map_or(0, |&j| tag(j));
                    side[base + 1] = others[behind..ahead.max(behind)]
                        .last()
                        .map_or(0, |&j| tag(j));
                    side[base + 2] = behind.checked_sub(1).map_or(0, |b| tag(others[b]));
                }
                let sample = Sample {
                    frame,
                    s: me.s,
                    lat: me.lat,
                    v: me.v,
                    a: me.a,
                    lat_v: me.lat_v,
                    lat_a: me.lat_a,
                    lane: lanes[i],
                    leader: lead.map_or(0, |l| l.id + 1),
                    follower: k.checked_sub(1).map_or(0, |f| tag(list[f])),
                    headway: lead.map_or(0.0, |l| l.s - me.s),
                    gap: lead.map_or(0.0, |l| l.s - l.length - me.s),
                    leader_v: lead.map_or(0.0, |l| l.v),
                    side,
                };
                self.push(dir, me, sample);
            }
        }
    }

    /// Appends `sample` to the track of vehicle `me`, creating the track if new.
    fn push(&mut self, dir: usize, me: &Vehicle, sample: Sample) {
        let index = &mut self.index[dir];
        let id = me.id as usize;
        if index.len() <= id {
            index.resize(id + 1, 0);
        }
        if index[id] == 0 {
            self.tracks.push(Track {
                id: 0,
                direction: dir,
                class: me.class,
                length: me.length,
                width: me.width,
                samples: Vec::new(),
                internal: me.id,
                spawn_step: me.spawn_step,
            });
            index[id] = self.tracks.len() as u32;
        }
        self.tracks[index[id] as usize - 1].samples.push(sample);
    }

    /// The tracks sorted by entry (spawn step, direction, spawn order), numbered
    /// from 1, with neighbour references rewritten to those ids.
    pub(crate) fn finish(mut self) -> Vec<Track> {
        self.tracks
            .sort_by_key(|t| (t.spawn_step, t.direction, t.internal));
        let mut ids: Vec<Vec<u32>> = self.index.iter().map(|ix| vec![0; ix.len()]).collect();
        for (k, t) in self.tracks.iter_mut().enumerate() {
            t.id = k as u32 + 1;
            ids[t.direction][t.internal as usize] = t.id;
        }
        for t in &mut self.tracks {
            let map = &ids[t.direction];
            let out = |tag: u32| {
                tag.checked_sub(1)
                    .and_then(|i| map.get(i as usize).copied())
                    .unwrap_or(0)
            };
            for s in &mut t.samples {
                s.leader = out(s.leader);
                s.follower = out(s.follower);
                for n in &mut s.side {
                    *n = out(*n);
                }
            }
        }
        self.tracks
    }
}
