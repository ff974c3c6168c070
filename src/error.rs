//! How a failed run is told from bad input. An error is bad input (exit status 2:
//! files, flags, configs) unless a [`RunFailure`] is in its chain (exit status 1: a
//! training that diverged, an output that could not be written).

/// A run that failed for a reason other than its input.
#[derive(Debug)]
pub struct RunFailure(pub String);

impl std::fmt::Display for RunFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for RunFailure {}

/// A [`RunFailure`] with `message`.
pub fn failure(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(RunFailure(message.into()))
}

/// The exit status of a command that ended with `e`: 1 for a failed run, 2 for bad
/// input.
pub fn exit_status(e: &anyhow::Error) -> u8 {
    if e.chain().any(|c| c.is::<RunFailure>()) {
        1
    } else {
        2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn failures_exit_1_through_any_context_and_the_rest_2() {
        let run: anyhow::Result<()> = Err(failure("training diverged"));
        let e = run.context("stage 2").context("strategy FT").unwrap_err();
        assert_eq!(exit_status(&e), 1);
        assert!(format!("{e:#}").contains("training diverged"));
        assert_eq!(exit_status(&anyhow::anyhow!("bad flag")), 2);
    }
}
