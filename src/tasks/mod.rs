//! The paper's applications: data generators, loaders, training recipes and evaluations.

pub mod cross;
pub mod filter_frames;
pub mod hand;
pub mod lane;
pub mod score;
pub mod wafer;

mod error;
pub use error::TaskError;

/// The generated seeds an evaluation runs: `--seeds K` from `--first-seed` on.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct SeedRange {
    /// Evaluate K generated seeds, from `--first-seed` on.
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// The first seed: 1 for the reported figures. Development seeds (e.g. 90..) are for
    /// choosing a recipe, so that 1..=5 stay a held-out test.
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
}

impl SeedRange {
    /// The seeds in order; a usage error when there are none or they overflow.
    pub fn list(&self) -> Result<Vec<u64>, TaskError> {
        let last = self.seeds.checked_sub(1).and_then(|n| self.first_seed.checked_add(n));
        let last = last.ok_or_else(|| TaskError::argument("--seeds", "at least 1, with the range within u64"))?;
        Ok((self.first_seed..=last).collect())
    }

    /// The last seed of the range (the first when it is empty), for titles.
    pub fn last(&self) -> u64 {
        self.first_seed.saturating_add(self.seeds.saturating_sub(1))
    }
}
