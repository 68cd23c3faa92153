//! Training progress on the terminal: the bar that the core's training callback
//! ([`crate::net::Progress`]) drives. The core itself draws nothing.

use std::io::IsTerminal;
use std::sync::Mutex;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::net::{Progress, TrainEvent};

/// A bar on stderr per training run when stderr is a terminal; `None` (nothing drawn) otherwise.
pub fn terminal() -> Option<Progress> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar: Mutex<Option<ProgressBar>> = Mutex::new(None);
    Some(Progress::new(move |event| {
        let mut bar = bar.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        match event {
            TrainEvent::Epoch { epoch, max_epochs, train_loss, validation_loss } => {
                let b = bar.get_or_insert_with(|| {
                    let b = ProgressBar::with_draw_target(Some(max_epochs as u64), ProgressDrawTarget::stderr());
                    if let Ok(style) = ProgressStyle::with_template("{bar:30} epoch {pos}/{len} {msg}") {
                        b.set_style(style);
                    }
                    b
                });
                b.set_message(format!("loss {train_loss:.4} valid {validation_loss:.4}"));
                b.set_position(epoch as u64);
            }
            TrainEvent::Finished => {
                if let Some(b) = bar.take() {
                    b.finish_and_clear();
                }
            }
        }
    }))
}
