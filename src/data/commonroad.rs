//! CommonRoad scenario XML reader (versions 2018a, 2018b, 2020a): the states of every
//! dynamic obstacle, positions of the rectangle centre in the scenario's map frame.
//! 2018a files give `<time>` in seconds, later versions in time steps.

use super::{
    input_error, parse_number, CoordFrame, Recording, RowOrder, TrackRow, TrackRows, VehicleClass,
};
use anyhow::Result;
use quick_xml::events::Event;
use std::path::Path;

#[derive(Default)]
struct Obstacle {
    id: i64,
    class: VehicleClass,
    dynamic: bool,
    length: f32,
    width: f32,
    states: Vec<State>,
}

#[derive(Default, Clone, Copy)]
struct State {
    line: u64,
    x: Option<f64>,
    y: Option<f64>,
    orientation: Option<f64>,
    interval: (Option<f64>, Option<f64>),
    time: Option<f64>,
}

/// Reads the dynamic obstacles of one CommonRoad XML file.
pub fn read(path: &Path) -> Result<Recording> {
    let text = String::from_utf8(super::read_input(path)?)
        .map_err(|e| input_error(path, None, format!("not UTF-8 text: {e}")))?;
    let mut reader = quick_xml::Reader::from_str(&text);
    // Events arrive in file order, so line numbers are counted incrementally.
    let (mut seen_pos, mut seen_line) = (0usize, 1u64);
    let mut line_at = |pos: u64| {
        let pos = (pos as usize).min(text.len());
        if pos > seen_pos {
            seen_line += text.as_bytes()[seen_pos..pos]
                .iter()
                .filter(|&&b| b == b'\n')
                .count() as u64;
            seen_pos = pos;
        }
        seen_line
    };
    let mut stack: Vec<Vec<u8>> = Vec::new();
    let mut step = None;
    let mut seconds = false;
    let mut obstacle: Option<Obstacle> = None;
    let mut state: Option<State> = None;
    let mut obstacles = Vec::new();
    loop {
        let pos = line_at(reader.buffer_position());
        let event = reader
            .read_event()
            .map_err(|e| input_error(path, Some(pos), format!("malformed XML: {e}")))?;
        match event {
            Event::Start(e) => {
                let name = e.name().as_ref().to_vec();
                match name.as_slice() {
                    b"commonRoad" => {
                        for a in e.attributes().flatten() {
                            let v = String::from_utf8_lossy(&a.value).into_owned();
                            match a.key.as_ref() {
                                b"timeStepSize" => {
                                    step =
                                        Some(parse_number(v.as_bytes(), path, pos, "timeStepSize")?)
                                }
                                b"commonRoadVersion" => seconds = v == "2018a",
                                _ => {}
                            }
                        }
                    }
                    b"dynamicObstacle" | b"obstacle"
                        if stack.last().map(Vec::as_slice) == Some(b"commonRoad") =>
                    {
                        let mut o = Obstacle {
                            dynamic: name == b"dynamicObstacle",
                            ..Default::default()
                        };
                        for a in e.attributes().flatten() {
                            if a.key.as_ref() == b"id" {
                                o.id = super::parse_integer(&a.value, path, pos, "obstacle id")?;
                            }
                        }
                        obstacle = Some(o);
                    }
                    b"initialState" | b"state" if obstacle.is_some() => {
                        state = Some(State {
                            line: pos,
                            ..Default::default()
                        });
                    }
                    _ => {}
                }
                stack.push(name);
            }
            Event::Text(t) => {
                let (Some(o), Some(leaf)) = (obstacle.as_mut(), stack.last()) else {
                    continue;
                };
                let parent = stack.len().checked_sub(2).map(|i| stack[i].as_slice());
                let raw: &[u8] = t.as_ref();
                let value = || parse_number(raw, path, pos, &String::from_utf8_lossy(leaf));
                match (leaf.as_slice(), parent) {
                    (b"type", _) => {
                        o.class = match String::from_utf8_lossy(raw).trim() {
                            "car" | "taxi" => VehicleClass::Car,
                            "truck" | "bus" => VehicleClass::Truck,
                            "motorcycle" => VehicleClass::Motorcycle,
                            _ => VehicleClass::Unknown,
                        }
                    }
                    (b"role", _) => o.dynamic = String::from_utf8_lossy(raw).trim() == "dynamic",
                    (b"length", Some(b"rectangle")) if state.is_none() => {
                        o.length = value()? as f32
                    }
                    (b"width", Some(b"rectangle")) if state.is_none() => o.width = value()? as f32,
                    _ => {
                        if let Some(s) = state.as_mut() {
                            let grand = stack.len().checked_sub(3).map(|i| stack[i].as_slice());
                            match (leaf.as_slice(), parent, grand) {
                                (b"x", Some(b"point"), Some(b"position")) => s.x = Some(value()?),
                                (b"y", Some(b"point"), Some(b"position")) => s.y = Some(value()?),
                                (b"exact", Some(b"orientation"), _) => {
                                    s.orientation = Some(value()?)
                                }
                                (b"intervalStart", Some(b"orientation"), _) => {
                                    s.interval.0 = Some(value()?)
                                }
                                (b"intervalEnd", Some(b"orientation"), _) => {
                                    s.interval.1 = Some(value()?)
                                }
                                (b"exact", Some(b"time"), _) => s.time = Some(value()?),
                                _ => {}
                            }
                        }
                    }
                }
            }
            Event::End(e) => {
                stack.pop();
                match e.name().as_ref() {
                    b"initialState" | b"state" => {
                        if let (Some(o), Some(s)) = (obstacle.as_mut(), state.take()) {
                            o.states.push(s);
                        }
                    }
                    b"dynamicObstacle" | b"obstacle"
                        if stack.last().map(Vec::as_slice) == Some(b"commonRoad") =>
                    {
                        if let Some(o) = obstacle.take() {
                            obstacles.push(o);
                        }
                    }
                    _ => {}
                }
            }
            Event::Eof => {
                if let Some(open) = stack.last() {
                    return Err(input_error(
                        path,
                        Some(pos),
                        format!(
                            "the file ends inside <{}> ({} elements open): truncated",
                            String::from_utf8_lossy(open),
                            stack.len()
                        ),
                    ));
                }
                break;
            }
            _ => {}
        }
    }
    let step = step.ok_or_else(|| {
        input_error(
            path,
            None,
            "no timeStepSize attribute on <commonRoad>: not a CommonRoad scenario",
        )
    })?;
    super::assemble::check_frame_rate(1.0 / step, path, None, &format!("timeStepSize {step} s"))?;
    let mut rows = TrackRows::new(path, RowOrder::Any);
    for o in obstacles.iter().filter(|o| o.dynamic) {
        for s in &o.states {
            let missing = |what: &str| {
                input_error(
                    path,
                    Some(s.line),
                    format!("state of obstacle {} has no {what}", o.id),
                )
            };
            let t = s.time.ok_or_else(|| missing("<time><exact>"))?;
            let frame = if seconds { (t / step).round() } else { t };
            let heading = s.orientation.or(match s.interval {
                (Some(a), Some(b)) => Some(0.5 * (a + b)),
                _ => None,
            });
            rows.push(TrackRow {
                line: s.line,
                group: 0,
                id: o.id,
                frame: frame as i64,
                x: s.x.ok_or_else(|| missing("position point x"))?,
                y: s.y.ok_or_else(|| missing("position point y"))?,
                lane: i32::MIN,
                heading: heading.ok_or_else(|| missing("orientation"))? as f32,
                length: o.length,
                width: o.width,
                class: o.class,
            });
        }
    }
    if rows.is_empty() {
        return Err(input_error(path, None, "no dynamic obstacle with states"));
    }
    let rec = rows.finish("commonroad", 1.0 / step, CoordFrame::Map)?;
    rec.check_units("CommonRoad metres")?;
    Ok(rec)
}
