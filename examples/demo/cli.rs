//! Command-line arguments of the demo.

use std::path::PathBuf;

/// Command-line options.
#[derive(Debug, Default, PartialEq)]
pub struct Args {
    /// Where to write the screenshot (headless mode).
    pub screenshot: Option<PathBuf>,
    /// Screenshot size in pixels.
    pub size: Option<[u32; 2]>,
}

/// Parses `--screenshot FILE` and `--size WxH`.
pub fn parse_args(args: impl IntoIterator<Item = String>) -> Result<Args, String> {
    let mut out = Args::default();
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--screenshot" => out.screenshot = Some(it.next().ok_or("--screenshot needs a file name")?.into()),
            "--size" => {
                let s = it.next().ok_or("--size needs WIDTHxHEIGHT")?;
                let (w, h) = s
                    .split_once('x')
                    .ok_or_else(|| format!("--size {s}: expected WIDTHxHEIGHT"))?;
                let parse = |v: &str| {
                    v.parse::<u32>()
                        .map_err(|_| format!("--size {s}: expected WIDTHxHEIGHT"))
                };
                out.size = Some([parse(w)?, parse(h)?]);
            }
            "-h" | "--help" => {
                return Err("usage: demo [--screenshot FILE.png [--size WIDTHxHEIGHT]]".into());
            }
            other => return Err(format!("unknown argument '{other}' (try --help)")),
        }
    }
    Ok(out)
}
