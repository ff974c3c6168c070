//! A chain's strategies trained in several processes at once (`--jobs`).
//!
//! On the 2-core AMD EPYC here a libtorch process gains nothing from its second thread
//! (stages 2–4 of the demo's FT took 13.3–13.6 s on one thread and 14.1–17.8 s on two;
//! four GAN epochs 21.2 against 19.6 s), while two one-thread processes side by side
//! each keep their speed. So a run spreads its strategies over one-thread jobs: this
//! process runs one group, and a child process (the caller's command, `grtp lifelong
//! --only … --job`) each other. Jobs are processes, not threads, because libtorch's random
//! generator is global to a process; every stage draws from its own seed, so a
//! strategy's numbers do not depend on which job ran it or beside what. They can depend
//! on a job's thread count, where libtorch sums in another order (EWC's last two demo
//! stages moved by up to 2e-5 m between one and two threads; the predictor's and GAN's
//! numbers did not move).

use crate::error::failure;
use crate::generative::evolve::Evolution;
use crate::strategies::Strategy;
use anyhow::{bail, Result};
use indicatif::ProgressBar;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use tch::Device;

/// How many jobs a run may train in at once, and the libtorch threads they share.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Jobs {
    /// Processes training at once, at most (1: this one alone).
    pub count: usize,
    /// libtorch CPU threads of all of them, shared out evenly (at least one each).
    pub threads: usize,
}

impl Jobs {
    /// `--jobs` and `--threads` (0: automatic) resolved for `device`. By default a run
    /// has one job per CPU thread (`threads`, else the CPUs this process may use) on a
    /// CPU and one job on a GPU.
    pub fn resolve(jobs: usize, threads: usize, device: Device) -> Jobs {
        let threads = match threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            t => t,
        };
        let count = match jobs {
            0 if device.is_cuda() => 1,
            0 => threads,
            j => j,
        };
        Jobs { count, threads }
    }
}

/// What a run needs to train in several jobs.
pub struct Workers<'a> {
    /// How many, with how many threads.
    pub jobs: Jobs,
    /// The command of a child job that runs the stages of these strategies of the same
    /// chain config and run directory as [`super::runner::Scope::Job`], on this many
    /// threads, quietly (`grtp -q lifelong --config … --out … --only A,B --job
    /// --threads T`).
    pub command: &'a dyn Fn(&[Strategy], usize) -> Command,
}

/// The strategies one job runs, and what it does besides.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Group {
    /// In the order the job runs them.
    pub strategies: Vec<Strategy>,
    /// Whether the job trains the first task's generator before its strategies.
    pub first_generator: bool,
    /// Whether the job computes the CKLD table after its strategies.
    pub ckld: bool,
}

/// The seconds a strategy took in the seed-1 demo of the eleventh session of 2026-12-25
/// (one thread per job), used only to balance the jobs. GRTP-D's and GRTP-T's exclude
/// the first task's generator and include the merge guard's solvers.
fn demo_seconds(s: Strategy) -> f64 {
    match s {
        Strategy::Jt => 170.0,
        Strategy::Fm => 0.0,
        Strategy::Ft => 45.0,
        Strategy::GrtpD => 507.0,
        Strategy::GrtpT => 559.0,
        Strategy::GrtpDReal => 145.0,
        Strategy::GrtpTReal => 147.0,
        Strategy::Er => 90.0,
        Strategy::Ewc => 52.0,
        Strategy::DerPp => 132.0,
        Strategy::Mir => 169.0,
        Strategy::AGem => 95.0,
    }
}

/// The first task's generator's seconds in the same demo (with the shared first model).
const FIRST_GENERATOR_SECONDS: f64 = 180.0;

/// The CKLD table's seconds in the same demo (its MDN fits).
const CKLD_SECONDS: f64 = 187.0;

/// Spreads `strategies` (and the CKLD table when `ckld`) over at most `jobs` groups.
/// The first group, which this process runs, also trains the first task's generator
/// (when a strategy needs it) and computes the CKLD table. The strategies that share
/// merged generators stay together (they train them on first use), and the longest
/// unit goes to the least loaded group first. In the other groups the strategies
/// without generators come first, so that their jobs do not wait for the first
/// generator; no group but the first is empty.
pub(crate) fn spread(strategies: &[Strategy], ckld: bool, jobs: usize) -> Vec<Group> {
    let first_generator = strategies.iter().any(|s| s.merged_generators().is_some());
    // (seconds, strategies)
    let mut units: Vec<(f64, Vec<Strategy>)> = strategies
        .iter()
        .filter(|s| s.merged_generators().is_none())
        .map(|&s| (demo_seconds(s), vec![s]))
        .collect();
    for evolution in [Evolution::Ldm, Evolution::Ltm] {
        let shared: Vec<Strategy> = strategies
            .iter()
            .copied()
            .filter(|s| s.merged_generators() == Some(evolution))
            .collect();
        if !shared.is_empty() {
            let seconds = shared.iter().map(|&s| demo_seconds(s)).sum();
            units.push((seconds, shared));
        }
    }
    // Stable: equal costs keep the config's order.
    units.sort_by(|a, b| b.0.total_cmp(&a.0));
    // The CKLD table may be a group's only work; the first generator goes with
    // strategies that need it.
    let count = jobs.clamp(1, (units.len() + usize::from(ckld)).max(1));
    let mut load = vec![0.0_f64; count];
    if first_generator {
        load[0] += FIRST_GENERATOR_SECONDS;
    }
    if ckld {
        load[0] += CKLD_SECONDS;
    }
    let mut groups = vec![
        Group {
            strategies: Vec::new(),
            first_generator: false,
            ckld: false,
        };
        count
    ];
    groups[0].first_generator = first_generator;
    groups[0].ckld = ckld;
    for (seconds, members) in units {
        let i = (0..count)
            .min_by(|&a, &b| load[a].total_cmp(&load[b]))
            .expect("at least one group");
        load[i] += seconds;
        groups[i].strategies.extend(members);
    }
    for g in &mut groups {
        let waits = !g.first_generator;
        g.strategies.sort_by_key(|s| {
            let position = strategies.iter().position(|x| x == s);
            (waits && s.merged_generators().is_some(), position)
        });
    }
    groups
}

/// The child jobs of a run; those still running when this is dropped (an error in
/// this process or another job) are killed.
pub(crate) struct Children {
    running: Vec<Job>,
}

/// One child job, and the thread that relays its stderr.
struct Job {
    strategies: Vec<Strategy>,
    child: Child,
    relay: Option<JoinHandle<()>>,
}

impl Job {
    /// Waits until everything the (ended) child wrote has been relayed.
    fn relayed(&mut self) {
        if let Some(r) = self.relay.take() {
            let _ = r.join();
        }
    }
}

impl Children {
    /// Starts one child job per group. A job's stderr (its errors and warnings) is
    /// written to this process's, past `bar`. On Linux a child is killed when this
    /// process dies, so a killed run leaves no job writing behind it.
    pub fn spawn(
        groups: &[Group],
        threads: usize,
        command: &dyn Fn(&[Strategy], usize) -> Command,
        bar: &ProgressBar,
    ) -> Result<Children> {
        let mut children = Children {
            running: Vec::new(),
        };
        for g in groups {
            let mut c = command(&g.strategies, threads);
            // A job's results are its files.
            c.stdout(Stdio::null()).stderr(Stdio::piped());
            die_with_parent(&mut c);
            let mut child = c.spawn().map_err(|e| {
                failure(format!(
                    "cannot start the job of {}: {e}",
                    names(&g.strategies)
                ))
            })?;
            let relay = child.stderr.take().map(|stderr| {
                let bar = bar.clone();
                std::thread::spawn(move || {
                    let mut lines = BufReader::new(stderr);
                    let mut line = Vec::new();
                    while lines.read_until(b'\n', &mut line).is_ok_and(|n| n > 0) {
                        let text = String::from_utf8_lossy(&line);
                        bar.suspend(|| eprint!("{text}"));
                        line.clear();
                    }
                })
            });
            children.running.push(Job {
                strategies: g.strategies.clone(),
                child,
                relay,
            });
        }
        Ok(children)
    }

    /// Whether every child has finished; the first failed child's error.
    pub fn finished(&mut self) -> Result<bool> {
        let mut i = 0;
        while i < self.running.len() {
            let job = &mut self.running[i];
            let status = job.child.try_wait().map_err(|e| {
                failure(format!(
                    "cannot watch the job of {}: {e}",
                    names(&job.strategies)
                ))
            })?;
            let Some(s) = status else {
                i += 1;
                continue;
            };
            let mut job = self.running.swap_remove(i);
            job.relayed();
            if s.success() {
                continue;
            }
            let what = format!("the job running {}", names(&job.strategies));
            // Bad input gives status 2 in the job as it would here.
            if s.code() == Some(2) {
                bail!("{what} refused its input (its error is above)");
            }
            let why = match s.code() {
                Some(_) => format!("failed ({s}; its error is above)"),
                None => format!("was killed ({s})"),
            };
            return Err(failure(format!(
                "{what} {why}; the other jobs were stopped, and the same command resumes \
                 the run"
            )));
        }
        Ok(self.running.is_empty())
    }

    /// Waits for every child; the first failed child's error.
    pub fn wait(&mut self) -> Result<()> {
        while !self.finished()? {
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for job in &mut self.running {
            let _ = job.child.kill();
            let _ = job.child.wait();
            job.relayed();
        }
    }
}

/// Sets its flag when dropped.
pub(crate) struct SetOnDrop<'a>(pub &'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

fn names(strategies: &[Strategy]) -> String {
    strategies
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(target_os = "linux")]
fn die_with_parent(c: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl, getppid and _exit are async-signal-safe, as code between fork and
    // exec must be.
    let parent = std::process::id() as libc::pid_t;
    unsafe {
        c.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // This process may have died before the prctl.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
fn die_with_parent(_: &mut Command) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_spreads_over_two_jobs_with_each_merged_generator_in_one() {
        let groups = spread(&Strategy::ALL, true, 2);
        assert_eq!(groups.len(), 2);
        assert!(groups[0].ckld && !groups[1].ckld);
        assert!(groups[0].first_generator && !groups[1].first_generator);
        // The other job reaches its generators last.
        let other = &groups[1].strategies;
        let with_generators = other.iter().position(|s| s.merged_generators().is_some());
        assert!(with_generators
            .is_some_and(|i| other[i..].iter().all(|s| s.merged_generators().is_some())));
        let job_of = |s: Strategy| groups.iter().position(|g| g.strategies.contains(&s));
        assert_eq!(job_of(Strategy::GrtpD), job_of(Strategy::GrtpDReal));
        assert_eq!(job_of(Strategy::GrtpT), job_of(Strategy::GrtpTReal));
        // The LDM and LTM chains, the demo's two longest units, go to different jobs.
        assert_ne!(job_of(Strategy::GrtpD), job_of(Strategy::GrtpT));
        // As the demo of the eleventh session measured them: this process with the LDM chain.
        assert_eq!(job_of(Strategy::GrtpD), Some(0));
        let all = groups[0].strategies.len() + groups[1].strategies.len();
        assert_eq!(all, Strategy::ALL.len());
        // One job, or more jobs than units: no empty group.
        assert_eq!(spread(&Strategy::ALL, true, 1).len(), 1);
        // A strategy and its generator alone stay in one job.
        assert_eq!(spread(&[Strategy::GrtpD], false, 2).len(), 1);
        let many = spread(&[Strategy::Ft, Strategy::Er], false, 8);
        assert_eq!(many.len(), 2);
        assert!(many.iter().all(|g| g.strategies.len() == 1));
    }

    #[test]
    fn jobs_default_to_one_per_thread_on_a_cpu_and_one_on_a_gpu() {
        let jobs = |j, t, d| {
            let r = Jobs::resolve(j, t, d);
            (r.count, r.threads)
        };
        assert_eq!(jobs(0, 2, Device::Cpu), (2, 2));
        assert_eq!(jobs(0, 1, Device::Cpu), (1, 1));
        assert_eq!(jobs(0, 4, Device::Cuda(0)), (1, 4));
        assert_eq!(jobs(3, 5, Device::Cpu), (3, 5));
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(jobs(0, 0, Device::Cpu), (cpus, cpus));
    }
}
