//! The checkpoint on disk: two slots of [`CHECKPOINT_BYTES`] in one mapped file. Each step
//! writes the slot that does not hold the newest checkpoint (a memory copy, no system call on
//! the control path); a restart takes the newest slot whose checksum holds, so a write cut
//! short by SIGKILL costs one step, never the pose. Files of one slot (written before) are
//! read too.

use crate::estimator::{
    CHECKPOINT_BYTES, CalibrationPrior, Checkpoint, CheckpointError, Estimator,
};
use crate::{ekf::EkfParams, glitch::GlitchParams};

/// Size of the two-slot file [bytes].
pub const FILE_BYTES: usize = 2 * CHECKPOINT_BYTES;

/// The newest valid checkpoint in `bytes` (a two-slot file, or one checkpoint of an older
/// version), and the slot it came from.
pub fn newest(
    bytes: &[u8],
    glitch: GlitchParams,
    ekf: EkfParams,
) -> Result<(Checkpoint, usize), CheckpointError> {
    if bytes.len() != FILE_BYTES {
        return Checkpoint::read(bytes, glitch, ekf).map(|c| (c, 0));
    }
    let slots = [
        Checkpoint::read(&bytes[..CHECKPOINT_BYTES], glitch, ekf),
        Checkpoint::read(&bytes[CHECKPOINT_BYTES..], glitch, ekf),
    ];
    let age = |c: &Checkpoint| (c.next_fused_sequence, c.next_dead_reckoning_sequence);
    match slots {
        [Ok(a), Ok(b)] => Ok(if age(&b) > age(&a) { (b, 1) } else { (a, 0) }),
        [Ok(a), Err(_)] => Ok((a, 0)),
        [Err(_), Ok(b)] => Ok((b, 1)),
        [Err(error), Err(_)] => Err(error),
    }
}

/// Where a start's state came from ([`load_or_origin`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Resumed {
    /// From the newest valid slot, `slot`; `recalibrated` when the configured calibration
    /// differed from the checkpoint's and was applied.
    Checkpoint { slot: usize, recalibrated: bool },
    /// At the origin: asked to start fresh.
    Fresh,
    /// At the origin: no checkpoint file yet.
    NoFile,
    /// At the origin: the file is there but no slot is valid, or it cannot be read (why).
    Unusable(String),
}

/// The state to start from: the origin (with `prior`) when `fresh` or when `path` holds no
/// valid checkpoint, else its newest valid checkpoint with the configured calibration
/// applied; with the slot it came from (0 for the origin) and what happened, for the log.
pub fn load_or_origin(
    path: &std::path::Path,
    fresh: bool,
    params: EkfParams,
    prior: CalibrationPrior,
) -> (Checkpoint, usize, Resumed) {
    let origin = Checkpoint {
        estimator: Estimator::with_prior(GlitchParams::default(), params, prior),
        next_dead_reckoning_sequence: 1,
        next_fused_sequence: 1,
    };
    if fresh {
        return (origin, 0, Resumed::Fresh);
    }
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
            return (origin, 0, Resumed::NoFile);
        }
        Err(error) => {
            return (
                origin,
                0,
                Resumed::Unusable(format!("cannot read it: {error}")),
            );
        }
    };
    match newest(&bytes, GlitchParams::default(), params) {
        Ok((mut checkpoint, slot)) => {
            let recalibrated = checkpoint.estimator.reconfigure(prior);
            (checkpoint, slot, Resumed::Checkpoint { slot, recalibrated })
        }
        Err(error) => (origin, 0, Resumed::Unusable(error.to_string())),
    }
}

/// Writes checkpoints into alternate slots of a mapped two-slot file.
#[derive(Debug)]
pub struct CheckpointFile {
    map: reckon_kit::mapped::MappedFile,
    next_slot: usize,
    scratch: [u8; CHECKPOINT_BYTES],
}

impl CheckpointFile {
    /// Maps `path` as a two-slot file; `newest_slot` is where the checkpoint resumed from
    /// lives (the first write goes to the other slot, so it survives a torn first write).
    pub fn open(path: &std::path::Path, newest_slot: usize) -> anyhow::Result<Self> {
        Ok(Self {
            map: reckon_kit::mapped::MappedFile::open(path, FILE_BYTES)?,
            next_slot: (newest_slot + 1) % 2,
            scratch: [0; CHECKPOINT_BYTES],
        })
    }

    /// Stores `checkpoint` into the next slot; allocates nothing, makes no system call.
    pub fn store(&mut self, checkpoint: &Checkpoint) {
        checkpoint.write(&mut self.scratch);
        let start = self.next_slot * CHECKPOINT_BYTES;
        self.map.bytes_mut()[start..start + CHECKPOINT_BYTES].copy_from_slice(&self.scratch);
        self.next_slot = (self.next_slot + 1) % 2;
    }

    /// Flushes to the disk (at a clean stop).
    pub fn sync(&self) -> std::io::Result<()> {
        self.map.sync()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::Estimator;

    fn checkpoint(sequence: u64) -> Checkpoint {
        Checkpoint {
            estimator: Estimator::new(GlitchParams::default(), EkfParams::default()),
            next_dead_reckoning_sequence: sequence,
            next_fused_sequence: sequence,
        }
    }

    #[test]
    fn the_newest_valid_slot_wins_and_a_torn_one_costs_one_step() {
        let dir = std::env::temp_dir().join(format!("reckon-ckpt-{}", std::process::id()));
        reckon_kit::paths::ensure_private_dir(&dir, false).unwrap();
        let path = dir.join("odometry.checkpoint");
        let mut file = CheckpointFile::open(&path, 1).unwrap();
        for sequence in 1..=5 {
            file.store(&checkpoint(sequence));
        }
        drop(file);
        let mut bytes = std::fs::read(&path).unwrap();
        let read = |b: &[u8]| newest(b, GlitchParams::default(), EkfParams::default());
        let (newest_checkpoint, slot) = read(&bytes).unwrap();
        assert_eq!((newest_checkpoint.next_fused_sequence, slot), (5, 0));
        // A write of 6 cut short in slot 1: 5 is still there.
        bytes[CHECKPOINT_BYTES + 40] ^= 0xff;
        let (still, _) = read(&bytes).unwrap();
        assert_eq!(still.next_fused_sequence, 5);
        // Slot 0 torn instead: 4, one step older.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[40] ^= 0xff;
        assert_eq!(read(&bytes).unwrap().0.next_fused_sequence, 4);
        // Both torn: refused.
        bytes[CHECKPOINT_BYTES + 40] ^= 0xff;
        assert_eq!(read(&bytes).unwrap_err(), CheckpointError::Checksum);
        // A one-slot file of before still reads.
        let mut one = [0u8; CHECKPOINT_BYTES];
        checkpoint(9).write(&mut one);
        assert_eq!(read(&one).unwrap().0.next_fused_sequence, 9);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_start_resumes_the_newest_checkpoint_or_says_why_it_starts_at_the_origin() {
        let dir = std::env::temp_dir().join(format!("reckon-ckpt-load-{}", std::process::id()));
        reckon_kit::paths::ensure_private_dir(&dir, false).unwrap();
        let path = dir.join("odometry.checkpoint");
        let load = |fresh| {
            load_or_origin(
                &path,
                fresh,
                EkfParams::default(),
                CalibrationPrior::default(),
            )
        };
        let (origin, slot, why) = load(false);
        assert_eq!(
            (origin.next_fused_sequence, slot, why),
            (1, 0, Resumed::NoFile)
        );
        std::fs::write(&path, b"not a checkpoint").unwrap();
        let (origin, _, why) = load(false);
        assert_eq!(origin.next_fused_sequence, 1);
        assert!(matches!(why, Resumed::Unusable(_)), "{why:?}");
        std::fs::remove_file(&path).unwrap();
        let mut file = CheckpointFile::open(&path, 1).unwrap();
        for sequence in 1..=3 {
            file.store(&checkpoint(sequence));
        }
        drop(file);
        let (resumed, slot, why) = load(false);
        assert_eq!(resumed.next_fused_sequence, 3);
        assert_eq!(
            why,
            Resumed::Checkpoint {
                slot,
                recalibrated: false
            }
        );
        let (fresh, _, why) = load(true);
        assert_eq!((fresh.next_fused_sequence, why), (1, Resumed::Fresh));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
