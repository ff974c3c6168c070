//! The `grtp` command line.

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use grtp::baseline::CvVariant;
use grtp::data::columns::{ColumnMap, CsvOptions, Units};
use grtp::data::CoordFrame;
use grtp::experiments::compare::{self, Contender};
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::predictor::settings::TrainSettings;
use grtp::predictor::{self, DeviceChoice, Precision};
use grtp::scenes::SceneParams;
use grtp::store;
use std::path::PathBuf;
use std::process::ExitCode;

mod divergence;
mod gan;
mod lifelong;

/// Lifelong vehicle trajectory prediction with generative replay.
#[derive(Parser)]
#[command(name = "grtp", version, about)]
struct Cli {
    /// Hide progress bars.
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate traffic with a built-in preset and write it in a real raw format.
    Simulate(SimulateArgs),
    /// Read raw recordings, cut prediction scenes and write one task.
    Ingest(Box<IngestArgs>),
    /// Print the counts and statistics of a task.
    Inspect(InspectArgs),
    /// The demo: simulate five presets, ingest them, CKLD, and every strategy on the chain.
    Demo(lifelong::DemoArgs),
    /// Run (or resume) a lifelong chain from a TOML config: every strategy, metrics, report.
    Lifelong(lifelong::LifelongArgs),
    /// Train the task model on the training splits of one or more tasks.
    Train(Box<TrainArgs>),
    /// Table II: train and test CV, S-LSTM, CS-LSTM and the task model on tasks.
    Compare(Box<CompareArgs>),
    /// Test-split RMSE (m) at 1–5 s, ADE and FDE of a trained model on a task.
    Evaluate(EvaluateArgs),
    /// Write a trained model's test-split predictions (safetensors, metres).
    Predict(PredictArgs),
    /// Draw a model's predictions of a few test scenes to a PNG (and JSON beside it).
    Plot(PlotArgs),
    /// CKLD between tasks: one MDN per task, the full matrix as JSON, Markdown and PNG.
    Divergence(Box<divergence::DivergenceArgs>),
    /// R2GAN generative memory: train / evolve a generator, sample it into a task.
    Gan {
        #[command(subcommand)]
        which: gan::GanCommand,
    },
    /// Baselines on a task's test split.
    Baseline {
        #[command(subcommand)]
        which: BaselineCommand,
    },
}

#[derive(Subcommand)]
enum BaselineCommand {
    /// Constant velocity: plain two-point extrapolation or the Kalman filter (the CV
    /// baseline of the CS-LSTM paper).
    Cv(BaselineArgs),
}

#[derive(Args)]
pub struct DeviceArgs {
    /// Compute device.
    #[arg(long, value_enum, default_value = "auto")]
    pub device: DeviceChoice,
    /// CPU threads for libtorch (0: its default, all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Inference arithmetic (evaluate, predict, plot; training is always f32).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: Precision,
}

#[derive(Args)]
struct TrainArgs {
    /// Task directory to train on (repeat for joint training).
    #[arg(long = "task", required = true)]
    tasks: Vec<PathBuf>,
    /// Model directory to write (resumed when it holds an unfinished run).
    #[arg(long)]
    out: PathBuf,
    /// Seed of initialisation and batch order.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    training: TrainSettings,
    #[command(flatten)]
    device: DeviceArgs,
}

#[derive(Args)]
struct CompareArgs {
    /// Task directories (repeat): each contender trains and is tested on each.
    #[arg(long = "task", required = true)]
    tasks: Vec<PathBuf>,
    /// Output directory: table2.md, table2.json, rmse_by_horizon.png, models/.
    #[arg(long)]
    out: PathBuf,
    /// Contenders, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "cv-plain,cv-kalman,s-lstm,cs-lstm,grtp-small,grtp-large"
    )]
    models: Vec<Contender>,
    /// Seed of initialisation and batch order.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    training: TrainSettings,
    #[command(flatten)]
    device: DeviceArgs,
}

/// A trained model applied to a task.
#[derive(Args)]
struct ModelOnTask {
    /// Model directory.
    #[arg(long)]
    model: PathBuf,
    /// Task directory.
    #[arg(long)]
    task: PathBuf,
    #[command(flatten)]
    device: DeviceArgs,
}

impl DeviceArgs {
    /// The device of a command that always computes in f32; any other `--precision`
    /// is refused with `refusal`.
    pub fn f32_device(&self, refusal: &str) -> Result<tch::Device> {
        if self.precision != Precision::F32 {
            bail!("{refusal}");
        }
        predictor::device(self.device, self.threads)
    }
}

/// The name of the task a command writes into `out`: `--name` when given, else the
/// folder's own name; checked before any work, with the flag to change it.
pub fn task_name(given: Option<String>, out: &std::path::Path) -> Result<String> {
    if let Some(name) = given {
        store::check_task_name(&name).context("choose another --name")?;
        return Ok(name);
    }
    let folder = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    store::check_task_name(&folder).with_context(|| {
        format!(
            "the task is named after its --out folder {}; name it with --name",
            out.display()
        )
    })?;
    Ok(folder)
}

/// Reads every task directory of `dirs`.
pub fn read_tasks(dirs: &[PathBuf]) -> Result<Vec<store::Task>> {
    dirs.iter().map(|t| store::read_task(t)).collect()
}

impl ModelOnTask {
    /// Loads the model and the task; the `VarStore` owns the weights.
    fn load(
        &self,
    ) -> Result<(
        tch::Device,
        tch::nn::VarStore,
        predictor::model::TaskModel,
        store::Task,
    )> {
        let device = predictor::device(self.device.device, self.device.threads)?;
        let (vs, model, _card) = predictor::checkpoint::load_model(
            &self.model,
            device,
            self.device.precision.on(device),
        )?;
        Ok((device, vs, model, store::read_task(&self.task)?))
    }
}

#[derive(Args)]
struct EvaluateArgs {
    #[command(flatten)]
    on: ModelOnTask,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct PredictArgs {
    #[command(flatten)]
    on: ModelOnTask,
    /// Output file (safetensors).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct PlotArgs {
    #[command(flatten)]
    on: ModelOnTask,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Scenes to draw (1–12), spread evenly over the test split.
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u64).range(1..=12))]
    scenes: u64,
}

#[derive(Args)]
struct BaselineArgs {
    /// Task directory.
    #[arg(long)]
    task: PathBuf,
    /// plain: velocity of the last 0.4 s extrapolated; kalman: constant-velocity
    /// Kalman filter over the whole history.
    #[arg(long, value_enum, default_value_t)]
    variant: CvVariant,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct SimulateArgs {
    /// Preset: us-dense, us-congested, autobahn, urban-merge, us-dense-late.
    #[arg(long)]
    preset: String,
    /// Recorded minutes.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct IngestArgs {
    /// Raw input format.
    #[arg(long, value_enum)]
    format: Format,
    /// Input files (highD: any of the three files of a recording).
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Task directory to write.
    #[arg(long)]
    out: PathBuf,
    /// Task name (default: the directory name).
    #[arg(long)]
    name: Option<String>,
    /// Replace an existing task directory.
    #[arg(long)]
    force: bool,
    /// NGSIM DOT CSV export: location to keep (us-101, i-80, lankershim, peachtree).
    #[arg(long)]
    location: Option<String>,
    /// Column map for --format csv, e.g. id=Vehicle_ID,frame=Frame_ID,x=Local_X,y=Local_Y,lane=Lane_ID
    /// (keys: id, frame|time, x, y, lane, length, width, class, heading, group).
    #[arg(long)]
    columns: Option<ColumnMap>,
    /// Units of positions and sizes for --format csv: m or ft.
    #[arg(long)]
    units: Option<Units>,
    /// Frame rate of --format csv in Hz.
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Coordinates of --format csv: road (x lateral, y longitudinal) or map (rotate
    /// scenes into the target's heading).
    #[arg(long, value_enum, default_value = "road")]
    coords: CoordFrame,
    #[command(flatten)]
    scenes: SceneArgs,
}

#[derive(Args)]
struct SceneArgs {
    /// Keep scenes with this many vehicles, target included: MIN..MAX or N.
    #[arg(long, value_parser = parse_range)]
    vehicles: Option<(usize, usize)>,
    /// Keep scenes whose window starts at or after this time (s, or e.g. 7.5min).
    #[arg(long, value_parser = parse_seconds)]
    from: Option<f64>,
    /// Keep scenes whose window ends at or before this time (s, or e.g. 7.5min).
    #[arg(long, value_parser = parse_seconds)]
    to: Option<f64>,
    /// Lane width (m) for lane assignment by lateral offset (INTERACTION, CommonRoad,
    /// CSV without lanes).
    #[arg(long, default_value_t = 3.7)]
    lane_width: f64,
    /// One scene every N steps of 0.2 s.
    #[arg(long, default_value_t = 1)]
    scene_stride: usize,
    /// Clamp lane ids above N to N (CS-LSTM uses 6 for US-101).
    #[arg(long)]
    max_lane: Option<i32>,
}

#[derive(Args)]
struct InspectArgs {
    /// Task directory.
    task: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_range(s: &str) -> Result<(usize, usize), String> {
    let parse = |t: &str| {
        t.trim()
            .parse::<usize>()
            .map_err(|_| format!("'{t}' is not a count"))
    };
    match s.split_once("..").or_else(|| s.split_once('-')) {
        Some((a, b)) => Ok((parse(a)?, parse(b.trim_start_matches('='))?)),
        None => parse(s).map(|n| (n, n)),
    }
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    let t = s.trim();
    let (num, scale) = if let Some(m) = t.strip_suffix("min") {
        (m, 60.0)
    } else if let Some(v) = t.strip_suffix('s') {
        (v, 1.0)
    } else {
        (t, 1.0)
    };
    match num.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v * scale),
        _ => Err(format!(
            "'{s}' is not a time (seconds, or minutes with 'min')"
        )),
    }
}

fn main() -> ExitCode {
    // A closed pipe (`grtp inspect | head -1`) ends the process quietly, as it does
    // other Unix tools, instead of failing the next print.
    #[cfg(unix)]
    // SAFETY: restores the default action of one signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    grtp::cpu::configure_process();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(grtp::error::exit_status(&e))
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Simulate(a) => {
            let out = grtp::sim::simulate(&a.preset, a.minutes, a.seed, &a.out, !cli.quiet)?;
            println!(
                "{}: {} rows, {} vehicles, {:.0} s in {} format → {}",
                out.preset,
                out.rows,
                out.vehicles,
                out.simulated_s,
                out.format,
                a.out.display()
            );
            Ok(())
        }
        Command::Ingest(a) => run_ingest(*a, cli.quiet),
        Command::Inspect(a) => run_inspect(&a.task, a.json),
        Command::Demo(a) => lifelong::run_demo(a, cli.quiet),
        Command::Lifelong(a) => lifelong::run(a, cli.quiet),
        Command::Train(a) => run_train(*a, cli.quiet),
        Command::Compare(a) => run_compare(*a, cli.quiet),
        Command::Evaluate(a) => {
            let (device, _vs, model, task) = a.on.load()?;
            let report =
                predictor::inference::evaluate(&model, &task, grtp::scenes::Split::Test, device)?;
            print_report(&report, a.json)
        }
        Command::Predict(a) => {
            let (device, _vs, model, task) = a.on.load()?;
            let n = predictor::inference::predict(&model, &task, device, &a.out)?;
            println!("{n} test scenes predicted → {}", a.out.display());
            Ok(())
        }
        Command::Plot(a) => {
            let (device, _vs, model, task) = a.on.load()?;
            let drawn =
                grtp::report::plot::predictions(&model, &task, device, a.scenes as usize, &a.out)?;
            let json = a.out.with_extension("json");
            grtp::atomic::write_file(&json, &serde_json::to_vec_pretty(&drawn)?)?;
            println!(
                "{} scenes drawn → {} ({})",
                drawn.len(),
                a.out.display(),
                json.display()
            );
            Ok(())
        }
        Command::Divergence(a) => divergence::run(*a, cli.quiet),
        Command::Gan { which } => gan::run(which, cli.quiet),
        Command::Baseline {
            which: BaselineCommand::Cv(a),
        } => {
            let task = store::read_task(&a.task)?;
            let report = grtp::baseline::evaluate(
                &task,
                grtp::scenes::Split::Test,
                a.variant,
                &Default::default(),
            )?;
            print_report(&report, a.json)
        }
    }
}

fn print_report(report: &grtp::metrics::ErrorReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        print!("{}", report.markdown_table());
    }
    Ok(())
}

fn run_train(a: TrainArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("--precision applies to inference only; training is always f32")?;
    let opts = a.training.check(a.seed)?;
    let tasks = read_tasks(&a.tasks)?;
    let card = predictor::training::train(&tasks, &a.out, &opts, device, quiet)?;
    let v = card.validation.as_ref();
    println!(
        "{}: best epoch {} of {}, validation RMSE at 5 s {:.3} m → {}",
        a.out.display(),
        card.epoch,
        card.log.len(),
        v.map_or(f64::NAN, |r| r.last_rmse_m()),
        a.out.display()
    );
    Ok(())
}

fn run_compare(a: CompareArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("--precision applies to inference only; compare evaluates in f32")?;
    if a.training.architecture.is_some() || a.training.preset.is_some() {
        bail!("grtp compare trains every contender of --models in its own architecture and size; drop --architecture and --preset");
    }
    let opts = a.training.check(a.seed)?;
    let tasks = read_tasks(&a.tasks)?;
    let table = compare::run(&tasks, &a.models, &opts, &a.out, device, quiet)?;
    let files = compare::write(&table, &a.out)?;
    print!("{}", table.markdown());
    for f in files {
        println!("→ {}", f.display());
    }
    Ok(())
}

fn scene_params(a: &SceneArgs) -> SceneParams {
    SceneParams {
        vehicles: a.vehicles,
        from_s: a.from,
        to_s: a.to,
        lane_width_m: a.lane_width,
        scene_stride: a.scene_stride,
        max_lane: a.max_lane,
        ..SceneParams::default()
    }
}

fn run_ingest(a: IngestArgs, quiet: bool) -> Result<()> {
    let csv = match (a.format, a.columns) {
        (Format::Csv, Some(columns)) => Some(CsvOptions {
            columns,
            units: a
                .units
                .context("--format csv needs --units m or --units ft")?,
            rate_hz: a.rate,
            frame: a.coords,
        }),
        (Format::Csv, None) => bail!(
            "--format csv needs --columns (e.g. id=Vehicle_ID,frame=Frame_ID,x=Local_X,y=Local_Y)"
        ),
        (_, Some(_)) => bail!("--columns applies only to --format csv"),
        (_, None) => {
            if a.units.is_some() {
                bail!(
                    "--units applies only to --format csv (the other formats define their units)"
                );
            }
            None
        }
    };
    if a.location.is_some() && a.format != Format::Ngsim {
        bail!("--location applies only to --format ngsim");
    }
    let reader = ReaderOptions {
        format: a.format,
        location: a.location,
        csv,
    };
    let params = scene_params(&a.scenes);
    let name = task_name(a.name, &a.out)?;
    let (mut manifest, scenes) = ingest(&a.files, &reader, &params, &name, quiet)?;
    store::write_task(&a.out, &mut manifest, &scenes, a.force)?;
    let c = manifest.counts;
    println!(
        "{}: {} scenes (train {}, val {}, test {}), {:.2} neighbours per scene → {}",
        name,
        c.train + c.val + c.test,
        c.train,
        c.val,
        c.test,
        manifest.summary.mean_neighbours,
        a.out.display()
    );
    Ok(())
}

fn run_inspect(dir: &std::path::Path, json: bool) -> Result<()> {
    let task = store::read_task(dir)?;
    let m = &task.manifest;
    if json {
        let v = serde_json::json!({
            "name": m.name,
            "train": m.counts.train,
            "val": m.counts.val,
            "test": m.counts.test,
            "sources": m.sources,
            "scene_params": m.scene_params,
            "summary": m.summary,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let s = &m.summary;
    println!("task {}  ({} source file(s))", m.name, m.sources.len());
    println!(
        "  scenes      train {:>8}  val {:>8}  test {:>8}",
        m.counts.train, m.counts.val, m.counts.test
    );
    println!(
        "  neighbours  {:.2} per scene, {} vehicle rows",
        s.mean_neighbours, s.vehicle_rows
    );
    println!("  vehicles per scene:");
    let max = s
        .vehicles_histogram
        .values()
        .copied()
        .max()
        .unwrap_or(1)
        .max(1);
    for (n, c) in &s.vehicles_histogram {
        println!(
            "    {n:>3}  {c:>8}  {}",
            "#".repeat((40 * c / max) as usize)
        );
    }
    let row = |label: &str, st: &store::SceneStats| {
        println!(
            "  {label:<18} mean {:>7.2}  p5 {:>7.2}  p50 {:>7.2}  p95 {:>7.2}",
            st.mean, st.p5, st.p50, st.p95
        )
    };
    row("speed (m/s)", &s.speed_mps);
    row("accel (m/s²)", &s.acceleration_mps2);
    println!(
        "  lane changes       {:.1} % of scenes",
        100.0 * s.lane_change_share
    );
    Ok(())
}
