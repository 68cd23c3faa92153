//! Writes a development data set from the second person generator (`tasks::hand::video`) as a
//! user's folders: `OUT/train` and `OUT/test`, camera frames with both hands labelled, for
//! `expectd eval hand --train OUT/train --test OUT/test --raw`.
//! `cargo run --release --example hand_video -- SEED OUT [TRAIN_TAKES] [TEST_TAKES] [FRAMES]`.

use std::path::PathBuf;

use expectd::tasks::hand::video;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seed: u64 = args.next().ok_or("SEED OUT [TRAIN_TAKES] [TEST_TAKES] [FRAMES]")?.parse()?;
    let out = PathBuf::from(args.next().ok_or("OUT")?);
    let mut number =
        |default: usize| -> Result<usize, std::num::ParseIntError> { args.next().map_or(Ok(default), |n| n.parse()) };
    let (train_takes, test_takes, frames) = (number(24)?, number(3)?, number(300)?);
    // Train and test takes from disjoint seeds of this data seed.
    let takes =
        |first: u64, n: usize| (0..n as u64).map(|k| video::generate(frames, seed * 1000 + first + k)).collect::<Vec<_>>();
    video::write_folder(&out.join("train"), &takes(0, train_takes))?;
    video::write_folder(&out.join("test"), &takes(500, test_takes))?;
    println!("wrote {} ({train_takes} training and {test_takes} test takes of {frames} frames)", out.display());
    Ok(())
}
