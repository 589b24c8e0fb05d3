//! The replay's frames on disk as immutable segments beside the checkpoints, so that a checkpoint
//! writes only the frames since the one before (docs/design.md#bitwise-resume).
//!
//! Frame serial `s` (the s-th frame the run stored) lives in ring slot `s % frame_cap`. A segment
//! `checkpoints/frames-{start:012}-{end:012}.safetensors` holds serials `start..end` as one tensor
//! `frames`, written atomically (with its checksums, as a checkpoint) before the checkpoint that
//! lists it. A checkpoint lists, in its metadata (`replay_segments`), the segments that cover the
//! frames its ring holds (`written - filled .. written`); pruning keeps every segment a kept
//! checkpoint lists. A checkpoint with `replay.frames` inside (the format before segments) loads
//! as before.
use super::*;
use crate::checkpoint::{parse_segments, segment_name, CHECKPOINTS_DIR, SEGMENTS_META};
use std::path::Path;

fn show_segments(v: &[(u64, u64)]) -> String {
    let parts: Vec<String> = v.iter().map(|(a, b)| format!("{a}-{b}")).collect();
    parts.join(",")
}

impl Replay {
    /// Serials of the frames the ring holds now.
    fn live(&self) -> (u64, u64) {
        (self.written - self.filled as u64, self.written)
    }

    /// The frames of serials `a..b` (all in the ring), read back in serial order.
    fn read_serials<B: Backend>(&self, b: &mut B, (a, z): (u64, u64)) -> Result<FrameData> {
        let mut ids = Vec::new();
        // Runs of consecutive ring slots (a wrap splits the range in two).
        let mut s = a;
        while s < z {
            let id = (s % self.frame_cap as u64) as usize;
            let n = ((z - s) as usize).min(self.frame_cap - id);
            ids.push((id, n));
            s += n as u64;
        }
        let mut out = FrameData::new(self.kind);
        for (id, n) in ids {
            for (v, _) in self.slot_views(id, n) {
                out.read(b, v)?;
            }
        }
        Ok(out)
    }

    /// Writes the frames since the last segment as a new one into `run_dir`'s checkpoints
    /// folder and records in `ck` the segments that cover the ring (a fresh segment of the whole
    /// ring where the last one no longer joins it: a resume from a checkpoint of the old format,
    /// or more frames written since than the ring holds).
    pub fn save_segments<B: Backend>(
        &mut self,
        b: &mut B,
        ck: &mut Checkpoint,
        run_dir: &Path,
    ) -> Result<()> {
        let (lo, hi) = self.live();
        let joins = self.segments.last().is_some_and(|s| s.1 >= lo);
        let from = if joins { self.saved_upto.max(lo) } else { lo };
        if !joins {
            self.segments.clear();
        }
        if from < hi {
            let mut seg = Checkpoint::new();
            seg.set_meta("start", from);
            seg.set_meta("end", hi);
            self.read_serials(b, (from, hi))?.put(&mut seg, "frames");
            seg.save_as(run_dir, &segment_name(from, hi))?;
            self.segments.push((from, hi));
            self.saved_upto = hi;
        }
        self.segments.retain(|s| s.1 > lo);
        ck.set_meta(SEGMENTS_META, show_segments(&self.segments));
        ck.put_u64("replay.written", vec![self.written, self.filled as u64]);
        self.save_rest(b, ck)
    }

    /// The ring's frames from the segments `ck` lists, in `run_dir`'s checkpoints folder, as one
    /// run of words in slot order (`0..filled`).
    pub(super) fn load_segments(&mut self, ck: &Checkpoint, run_dir: &Path) -> Result<FrameData> {
        let bad = |why: String| Error::Checkpoint(format!("checkpoint: replay segments: {why}"));
        let counts = ck.u64("replay.written")?;
        let (written, filled) = match *counts {
            [w, f] if f as usize <= self.frame_cap && f <= w => (w, f as usize),
            _ => return Err(bad(format!("bad counts {counts:?}"))),
        };
        let list = parse_segments(ck.meta(SEGMENTS_META)?)
            .ok_or_else(|| bad("the list is not start-end pairs".into()))?;
        let (lo, hi) = (written - filled as u64, written);
        let w = self.kind.words();
        let mut slots = FrameData::zeros(self.kind, filled * w);
        let mut covered = lo;
        for &(a, z) in &list {
            let path = run_dir.join(CHECKPOINTS_DIR).join(segment_name(a, z));
            if a > covered || z <= covered {
                return Err(bad(format!(
                    "{} does not continue at frame {covered}",
                    path.display()
                )));
            }
            let seg = Checkpoint::load(&path).map_err(|e| {
                Error::Checkpoint(format!(
                    "{e} (a frames segment of this run's checkpoints; if it is gone, resume from \
                     an older checkpoint or start a new run directory)"
                ))
            })?;
            let data = FrameData::take(&seg, "frames", self.kind)?;
            if data.len() != (z - a) as usize * w {
                return Err(bad(format!(
                    "{} holds {} words, not {}",
                    path.display(),
                    data.len(),
                    (z - a) as usize * w
                )));
            }
            for s in covered.max(lo)..z.min(hi) {
                let slot = (s % self.frame_cap as u64) as usize;
                slots.copy_frame(&data, (s - a) as usize, slot, w);
            }
            covered = z;
        }
        if covered < hi && filled > 0 {
            return Err(bad(format!(
                "the listed segments end at frame {covered}, not {hi}"
            )));
        }
        self.written = written;
        self.segments = list;
        self.saved_upto = covered;
        Ok(slots)
    }
}

/// Frames as their stored words.
pub(super) enum FrameData {
    U32(Vec<u32>),
    F32(Vec<f32>),
}

impl FrameData {
    fn new(kind: FrameKind) -> Self {
        Self::zeros(kind, 0)
    }

    fn zeros(kind: FrameKind, len: usize) -> Self {
        match kind {
            FrameKind::Pixels { .. } => FrameData::U32(vec![0; len]),
            FrameKind::State { .. } => FrameData::F32(vec![0.0; len]),
        }
    }

    pub(super) fn take(ck: &Checkpoint, name: &str, kind: FrameKind) -> Result<Self> {
        Ok(match kind {
            FrameKind::Pixels { .. } => FrameData::U32(ck.u32(name)?.to_vec()),
            FrameKind::State { .. } => FrameData::F32(ck.f32(name)?.to_vec()),
        })
    }

    pub(super) fn len(&self) -> usize {
        match self {
            FrameData::U32(v) => v.len(),
            FrameData::F32(v) => v.len(),
        }
    }

    fn read<B: Backend>(&mut self, b: &mut B, v: View) -> Result<()> {
        match self {
            FrameData::U32(out) => out.extend(b.read_u32(v)?),
            FrameData::F32(out) => out.extend(b.read(v)?),
        }
        Ok(())
    }

    fn put(self, ck: &mut Checkpoint, name: &str) {
        match self {
            FrameData::U32(v) => ck.put_u32(name, v),
            FrameData::F32(v) => ck.put_f32(name, v),
        }
    }

    /// Frame `from` of `src` into frame slot `to` of `self` (`w` words a frame).
    fn copy_frame(&mut self, src: &FrameData, from: usize, to: usize, w: usize) {
        match (self, src) {
            (FrameData::U32(d), FrameData::U32(s)) => {
                d[to * w..][..w].copy_from_slice(&s[from * w..][..w])
            }
            (FrameData::F32(d), FrameData::F32(s)) => {
                d[to * w..][..w].copy_from_slice(&s[from * w..][..w])
            }
            _ => unreachable!("both of the replay's kind"),
        }
    }

    /// Writes words `at..` of `self` into `v`.
    pub(super) fn write_to<B: Backend>(&self, b: &mut B, v: View, at: usize) -> Result<()> {
        match self {
            FrameData::U32(f) => b.write_u32(v, &f[at..at + v.len]),
            FrameData::F32(f) => b.write(v, &f[at..at + v.len]),
        }
    }
}
