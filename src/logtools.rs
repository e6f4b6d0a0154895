//! `rig log info|recover|csv` and `rig plot`: thin wrappers over `rig_record::tools`, which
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
        /// Output file (default: standard output); never the input, and an existing MCAP file
        /// only with --force.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Overwrite an output that is an MCAP file.
        #[arg(long)]
        force: bool,
    },
}

/// `rig plot FILE -o out.png`
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// MCAP file; two or three draw them over each other (a recording and its `rig replay`,
    /// or two replays), each in its own colours, against its own start.
    #[arg(required = true, num_args = 1..=3, value_name = "FILE")]
    pub files: Vec<PathBuf>,
    /// PNG to write; never the input, and an existing MCAP file only with --force.
    #[arg(short, long, default_value = "plot.png")]
    pub output: PathBuf,
    /// Width in pixels (200–4000: a figure's memory grows with the product).
    #[arg(long, default_value_t = 1400, value_parser = clap::value_parser!(u32).range(200..=4000))]
    pub width: u32,
    /// Height in pixels (200–4000).
    #[arg(long, default_value_t = 1500, value_parser = clap::value_parser!(u32).range(200..=4000))]
    pub height: u32,
    /// Overwrite an output that is an MCAP file.
    #[arg(long)]
    pub force: bool,
}

/// Refuses an output that would destroy a log: the input itself (same device and inode, by
/// whatever name), or an existing MCAP file unless `force`.
pub fn check_output(input: &Path, output: &Path, force: bool) -> Result<(), String> {
    use std::os::unix::fs::MetadataExt;
    let Ok(out) = std::fs::metadata(output) else {
        return Ok(()); // not there yet
    };
    if let Ok(inp) = std::fs::metadata(input) {
        if (inp.dev(), inp.ino()) == (out.dev(), out.ino()) {
            return Err(format!(
                "{} is the input {}: refused (it would be overwritten before it is read)",
                output.display(),
                input.display()
            ));
        }
    }
    let mut magic = [0u8; 8];
    let is_mcap = std::fs::File::open(output)
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
        .is_ok()
        && magic == *b"\x89MCAP0\r\n";
    if is_mcap && !force {
        return Err(format!(
            "{} is an MCAP log: not overwritten without --force",
            output.display()
        ));
    }
    Ok(())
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
            force,
        } => {
            if let Some(out) = output {
                check_output(file, out, *force)?;
            }
            csv(file, topic, output.as_deref())
        }
    }
}

/// `rig log info FILE`: the report, several lines.
pub fn info(file: &Path) -> Result<String, String> {
    Ok(rig_record::tools::info(file)?.to_string())
}

/// `rig log recover FILE [-o OUT]`: one line saying what was written.
pub fn recover(file: &Path, output: Option<&Path>) -> Result<String, String> {
    let out = output
        .map(Path::to_path_buf)
        .unwrap_or_else(|| rig_record::tools::default_recover_output(file));
    Ok(format!("{}\n", rig_record::tools::recover(file, &out)?))
}

/// `rig log csv FILE TOPIC [-o OUT]`: rows to OUT (or stdout); returns a line for OUT only.
pub fn csv(file: &Path, topic: &str, output: Option<&Path>) -> Result<String, String> {
    match output {
        Some(path) => {
            let f = std::fs::File::create(path)
                .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
            let mut w = std::io::BufWriter::new(f);
            let rows = rig_record::tools::csv(file, topic, &mut w)?;
            w.flush()
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            Ok(format!("wrote {}: {rows} rows\n", path.display()))
        }
        None => {
            let stdout = std::io::stdout();
            let mut w = std::io::BufWriter::new(stdout.lock());
            rig_record::tools::csv(file, topic, &mut w)?;
            Ok(String::new())
        }
    }
}

/// `rig plot FILE [FILE ...] -o out.png`: one line saying what was drawn.
pub fn plot(args: &PlotArgs) -> Result<String, String> {
    for f in &args.files {
        check_output(f, &args.output, args.force)?;
    }
    let opts = rig_record::tools::PlotOptions {
        width: args.width,
        height: args.height,
    };
    let inputs: Vec<&Path> = args.files.iter().map(PathBuf::as_path).collect();
    let r = rig_record::tools::plot_runs(&inputs, &args.output, &opts)?;
    Ok(format!(
        "wrote {}: {:.1} s on the {} clock, {} samples, {} armed span(s)\n",
        r.output.display(),
        r.duration_s,
        match r.time_base {
            rig_record::tools::TimeBase::Board => "board",
            rig_record::tools::TimeBase::Wall => "wall",
        },
        r.samples,
        r.armed.len()
    ))
}
