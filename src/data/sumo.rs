//! SUMO floating-car-data reader (`sumo --fcd-output`): `<timestep time="…">` elements
//! holding one `<vehicle id x y angle speed lane type …/>` per vehicle, positions of
//! the front bumper's centre in the network's map frame (metres), any step length.
//! The file is streamed: memory grows with the rows kept, not with the XML text.

use super::VehicleClass;
use super::{input_error, parse_number, CoordFrame, Recording, RowOrder, TrackRow, TrackRows};
use anyhow::Result;
use quick_xml::events::{BytesStart, Event};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::Path;

/// Shortest and longest step lengths accepted (s): those of the frame rates every
/// reader accepts (1 ms to 10 s, which holds SUMO's sensible `--step-length` values).
const STEP_RANGE_S: (f64, f64) = (
    1.0 / super::assemble::FRAME_RATE_RANGE_HZ.1,
    1.0 / super::assemble::FRAME_RATE_RANGE_HZ.0,
);

/// A buffered reader that counts the newlines of the bytes the XML parser consumed, so
/// errors can name the line without holding the text.
struct LineCounter<R> {
    inner: R,
    newlines: u64,
}

impl<R: BufRead> std::io::Read for LineCounter<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.newlines += buf[..n].iter().filter(|&&b| b == b'\n').count() as u64;
        Ok(n)
    }
}

impl<R: BufRead> BufRead for LineCounter<R> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        self.inner.fill_buf()
    }

    fn consume(&mut self, amt: usize) {
        if let Ok(buf) = self.inner.fill_buf() {
            let n = amt.min(buf.len());
            self.newlines += buf[..n].iter().filter(|&&b| b == b'\n').count() as u64;
        }
        self.inner.consume(amt);
    }
}

/// One `<vehicle>` of one time step, before the step length is known.
struct Row {
    line: u64,
    time: f64,
    id: i64,
    x: f64,
    y: f64,
    angle: f64,
    lane: i32,
    length: f32,
    width: f32,
    class: VehicleClass,
}

/// The lane of a SUMO lane id (`edge_index`, internal lanes `:junction_k_index`) as
/// grtp numbers lanes, growing to the right: SUMO's index 0 is the rightmost lane, so
/// the lane is minus the index.
fn lane_number(id: &str) -> Option<i32> {
    let index = id.rsplit_once('_')?.1.parse::<i32>().ok()?;
    (index >= 0).then_some(-index)
}

/// Vehicle class from a SUMO vehicle type id or vClass name.
fn class_of(kind: &str) -> VehicleClass {
    let k = kind.to_ascii_lowercase();
    if ["truck", "trailer", "bus", "coach", "delivery"]
        .iter()
        .any(|w| k.contains(w))
    {
        VehicleClass::Truck
    } else if ["motorcycle", "moped", "bike", "bicycle"]
        .iter()
        .any(|w| k.contains(w))
    {
        VehicleClass::Motorcycle
    } else if ["car", "passenger", "default_vehtype", "taxi", "evehicle"]
        .iter()
        .any(|w| k.contains(w))
    {
        VehicleClass::Car
    } else {
        VehicleClass::Unknown
    }
}

/// Reads one SUMO FCD XML file.
pub fn read(path: &Path) -> Result<Recording> {
    let file = super::open_input(path)?;
    let mut reader = quick_xml::Reader::from_reader(LineCounter {
        inner: BufReader::with_capacity(1 << 16, file),
        newlines: 0,
    });
    let mut buf = Vec::new();
    let mut ids: HashMap<Vec<u8>, i64> = HashMap::new();
    let mut rows: Vec<Row> = Vec::new();
    let mut depth = 0usize;
    let (mut root, mut closed) = (false, false);
    let mut time: Option<f64> = None;
    loop {
        let line = reader.get_ref().newlines + 1;
        let event = reader
            .read_event_into(&mut buf)
            .map_err(|e| input_error(path, Some(line), format!("malformed XML: {e}")))?;
        let line = reader.get_ref().newlines + 1;
        match event {
            Event::Start(ref e) | Event::Empty(ref e) => {
                let empty = matches!(event, Event::Empty(_));
                match (depth, e.name().as_ref()) {
                    (0, b"fcd-export") => root = true,
                    (0, other) => {
                        return Err(input_error(
                            path,
                            Some(line),
                            format!(
                            "<{}> where SUMO FCD output starts with <fcd-export> (write it with \
                                 sumo --fcd-output FILE)",
                            String::from_utf8_lossy(other)
                        ),
                        ))
                    }
                    (1, b"timestep") => {
                        let [t] = attributes(e, [b"time"], path, line)?;
                        let t = t.ok_or_else(|| {
                            input_error(path, Some(line), "<timestep> without a time attribute")
                        })?;
                        let t = parse_number(t.as_bytes(), path, line, "timestep time")?;
                        if let Some(prev) = time.filter(|&p| t <= p) {
                            return Err(input_error(
                                path,
                                Some(line),
                                format!("timestep time {t} does not follow {prev}: time steps must increase"),
                            ));
                        }
                        time = Some(t);
                    }
                    (2, b"vehicle") => {
                        let t = time.expect("a vehicle is inside a timestep");
                        rows.push(vehicle(e, t, &mut ids, path, line)?);
                    }
                    _ => {}
                }
                if !empty {
                    depth += 1;
                }
            }
            Event::End(ref e) => {
                depth = depth.saturating_sub(1);
                if depth == 0 && e.name().as_ref() == b"fcd-export" {
                    closed = true;
                }
            }
            Event::Eof => break,
            _ => {}
        }
        buf.clear();
    }
    if !root {
        return Err(input_error(
            path,
            None,
            "no <fcd-export> element: not SUMO FCD output",
        ));
    }
    if !closed {
        return Err(input_error(
            path,
            Some(reader.get_ref().newlines + 1),
            "the file ends inside <fcd-export>: it is truncated (was SUMO still running?)",
        ));
    }
    if rows.is_empty() {
        return Err(input_error(path, None, "no <vehicle> in any <timestep>"));
    }
    let step = step_length(&rows, path)?;
    let mut track_rows = TrackRows::new(path, RowOrder::Any);
    for r in &rows {
        let frame = r.time / step;
        if (frame - frame.round()).abs() > 1e-3 {
            return Err(input_error(
                path,
                Some(r.line),
                format!(
                    "timestep time {} is not a multiple of the step length {step} s",
                    r.time
                ),
            ));
        }
        // SUMO's angle: degrees clockwise from north; headings here: radians from +x.
        let heading = (90.0 - r.angle).to_radians();
        track_rows.push(TrackRow {
            line: r.line,
            group: 0,
            id: r.id,
            frame: frame.round() as i64,
            x: r.x,
            y: r.y,
            lane: r.lane,
            heading: heading.sin().atan2(heading.cos()) as f32,
            length: r.length,
            width: r.width,
            class: r.class,
        });
    }
    drop(rows);
    let rec = track_rows.finish("sumo-fcd", 1.0 / step, CoordFrame::Map)?;
    rec.check_units("SUMO metres")?;
    Ok(rec)
}

/// The step length: the shortest time between consecutive time steps.
fn step_length(rows: &[Row], path: &Path) -> Result<f64> {
    let mut times: Vec<f64> = rows.iter().map(|r| r.time).collect();
    times.dedup();
    let step = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    if !step.is_finite() {
        return Err(input_error(
            path,
            None,
            "vehicles at only one time step: a track needs several",
        ));
    }
    let (lo, hi) = STEP_RANGE_S;
    if !(lo..=hi).contains(&step) {
        return Err(input_error(
            path,
            None,
            format!("step length {step} s is outside {lo}..{hi} s"),
        ));
    }
    Ok(step)
}

/// The values of attributes `keys` of `e`, unescaped, in one pass over its attributes.
fn attributes<const N: usize>(
    e: &BytesStart,
    keys: [&[u8]; N],
    path: &Path,
    line: u64,
) -> Result<[Option<String>; N]> {
    let malformed = |err: &dyn std::fmt::Display| {
        input_error(path, Some(line), format!("malformed attribute: {err}"))
    };
    let mut values = [const { None }; N];
    for a in e.attributes() {
        let a = a.map_err(|err| malformed(&err))?;
        if let Some(i) = keys.iter().position(|k| *k == a.key.as_ref()) {
            values[i] = Some(
                a.unescape_value()
                    .map_err(|err| malformed(&err))?
                    .into_owned(),
            );
        }
    }
    Ok(values)
}

fn vehicle(
    e: &BytesStart,
    time: f64,
    ids: &mut HashMap<Vec<u8>, i64>,
    path: &Path,
    line: u64,
) -> Result<Row> {
    let [name, x, y, angle, lane, length, width, kind] = attributes(
        e,
        [
            b"id", b"x", b"y", b"angle", b"lane", b"length", b"width", b"type",
        ],
        path,
        line,
    )?;
    let need = |v: Option<String>, key: &str| -> Result<f64> {
        let v = v.ok_or_else(|| {
            input_error(
                path,
                Some(line),
                format!("<vehicle> without the {key} attribute"),
            )
        })?;
        parse_number(v.as_bytes(), path, line, key)
    };
    let name = name.ok_or_else(|| input_error(path, Some(line), "<vehicle> without an id"))?;
    let next = ids.len() as i64;
    let id = *ids.entry(name.into_bytes()).or_insert(next);
    let optional = |v: Option<String>, key: &str| -> Result<f32> {
        match v {
            Some(v) => Ok(parse_number(v.as_bytes(), path, line, key)? as f32),
            None => Ok(0.0),
        }
    };
    let lane = match lane {
        Some(l) => lane_number(&l).ok_or_else(|| {
            input_error(
                path,
                Some(line),
                format!("lane '{l}' is not a SUMO lane id (edge_index)"),
            )
        })?,
        None => i32::MIN,
    };
    Ok(Row {
        line,
        time,
        id,
        x: need(x, "x")?,
        y: need(y, "y")?,
        angle: need(angle, "angle")?,
        lane,
        length: optional(length, "length")?,
        width: optional(width, "width")?,
        class: kind.map(|t| class_of(&t)).unwrap_or_default(),
    })
}
