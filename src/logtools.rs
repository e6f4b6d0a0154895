//! `rig log info|recover|csv` and `rig plot`: thin wrappers over `rig_logger::tools`, which
//! holds the logic (lenient reading of complete or crash-truncated MCAP files, recovery, CSV
//! export, the PNG figure). This module only owns the command-line shape and the wording.

use clap::{Args, Subcommand};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `rig log …`
#[derive(Subcommand, Debug)]
pub enum LogCmd {
    /// Channels, message counts, time span, seq gaps per topic, complete or truncated.
    Info {
        /// MCAP file written by rig-logger.
        file: PathBuf,
    },
    /// Rewrite a file cut off by a crash (no footer, partial last chunk) into a valid one.
    Recover {
        /// The damaged MCAP file.
        file: PathBuf,
        /// Output file (default: FILE with `.recovered.mcap`); never overwritten.
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
    /// One topic to CSV with a header row (measurement, state, command, actuation, truth, …).
    Csv {
        /// MCAP file.
        file: PathBuf,
        /// Topic: `state`, `rig/state` or `/rig/state`; `latency/io`; `log`.
        topic: String,
        /// Output file (default: standard output).
        #[arg(short, long)]
        output: Option<PathBuf>,
    },
}

/// `rig plot FILE -o out.png`
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// MCAP file.
    pub file: PathBuf,
    /// PNG to write.
    #[arg(short, long, default_value = "plot.png")]
    pub output: PathBuf,
    /// Width in pixels.
    #[arg(long, default_value_t = 1400)]
    pub width: u32,
    /// Height in pixels.
    #[arg(long, default_value_t = 1500)]
    pub height: u32,
}

/// Runs a `rig log` subcommand; the returned text goes to standard output (for `csv` without
/// `-o` the rows were already written there and the text is empty).
pub fn run_log(cmd: &LogCmd) -> Result<String, String> {
    match cmd {
        LogCmd::Info { file } => info(file),
        LogCmd::Recover { file, output } => recover(file, output.as_deref()),
        LogCmd::Csv {
            file,
            topic,
            output,
        } => csv(file, topic, output.as_deref()),
    }
}

/// `rig log info FILE`: the report, several lines.
pub fn info(file: &Path) -> Result<String, String> {
    Ok(rig_logger::tools::info(file)?.to_string())
}

/// `rig log recover FILE [-o OUT]`: one line saying what was written.
pub fn recover(file: &Path, output: Option<&Path>) -> Result<String, String> {
    let out = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| rig_logger::tools::default_recover_output(file));
    Ok(format!("{}\n", rig_logger::tools::recover(file, &out)?))
}

/// `rig log csv FILE TOPIC [-o OUT]`: rows to OUT (or stdout); returns a line for OUT only.
pub fn csv(file: &Path, topic: &str, output: Option<&Path>) -> Result<String, String> {
    match output {
        Some(path) => {
            let f = std::fs::File::create(path)
                .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
            let mut w = std::io::BufWriter::new(f);
            let rows = rig_logger::tools::csv(file, topic, &mut w)?;
            w.flush()
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            Ok(format!("wrote {}: {rows} rows\n", path.display()))
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = std::io::BufWriter::new(stdout.lock());
            rig_logger::tools::csv(file, topic, &mut w)?;
            Ok(String::new())
        }
    }
}

/// `rig plot FILE -o out.png`: one line saying what was drawn.
pub fn plot(args: &PlotArgs) -> Result<String, String> {
    let opts = rig_logger::tools::PlotOptions {
        width: args.width,
        height: args.height,
    };
    let r = rig_logger::tools::plot(&args.file, &args.output, &opts)?;
    Ok(format!(
        "wrote {}: {:.1} s on the {} clock, {} samples, {} armed span(s)\n",
        r.output.display(),
        r.duration_s,
        match r.time_base {
            rig_logger::tools::TimeBase::Board => "board",
            rig_logger::tools::TimeBase::Wall => "wall",
        },
        r.samples,
        r.armed.len()
    ))
}
