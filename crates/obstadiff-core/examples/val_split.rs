//! Prints the held-out episodes for each `N:RATIO:SEED` argument, one JSON line per case:
//! `{"n":..,"ratio":..,"seed":..,"val":[..],"order":[..]}`, or `"error"` for a refused
//! case. scripts/check_val_split.py compares these lines with numpy.

use std::process::ExitCode;

use obstadiff_core::val_split::{choice_order, val_episodes};
use serde_json::json;

fn main() -> ExitCode {
    let cases: Result<Vec<_>, String> = std::env::args().skip(1).map(|a| parse(&a)).collect();
    let cases = match cases {
        Ok(cases) => cases,
        Err(message) => {
            eprintln!("{message}\nusage: val_split N:RATIO:SEED ...");
            return ExitCode::from(2);
        }
    };
    for (n, ratio, seed) in cases {
        let line = match (val_episodes(n, ratio, seed), choice_order(n, ratio, seed)) {
            (Ok(val), Ok(order)) => {
                json!({"n": n, "ratio": ratio, "seed": seed, "val": val, "order": order})
            }
            (Err(e), _) | (_, Err(e)) => {
                json!({"n": n, "ratio": ratio, "seed": seed, "error": e.to_string()})
            }
        };
        println!("{line}");
    }
    ExitCode::SUCCESS
}

fn parse(arg: &str) -> Result<(usize, f64, u64), String> {
    let bad = || format!("cannot read {arg:?} as N:RATIO:SEED");
    let mut parts = arg.split(':');
    let (Some(n), Some(ratio), Some(seed), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad());
    };
    Ok((
        n.parse().map_err(|_| bad())?,
        ratio.parse().map_err(|_| bad())?,
        seed.parse().map_err(|_| bad())?,
    ))
}
