//! The replay buffer, on the device. Each rendered frame is stored once (uint8, four to a word);
//! a transition is a row of `stack + 1` frame ids (obs = the first `stack`, next obs = the last
//! `stack`), its action and its reward, so obs and next obs share storage and a frame shared by
//! three stacks is stored once. State observations are stored the same way as f32 rows with a
//! stack of 1. The host keeps only the ring positions; batches are drawn on the device
//! (`sample_batch`).
use crate::backend::{Backend, Buf, DType, FrameChunks, View};
use crate::checkpoint::Checkpoint;
use crate::error::Error;
use crate::Result;
use std::path::Path;

mod segments;
use segments::FrameData;

/// A uint8 frame as the device stores it: four bytes to a little-endian u32, the last word
/// zero-padded, so every frame starts on a whole word (as `augment` reads them).
pub fn pack_frame(bytes: &[u8]) -> impl Iterator<Item = u32> + '_ {
    bytes.chunks(4).map(|c| {
        let mut q = [0u8; 4];
        q[..c.len()].copy_from_slice(c);
        u32::from_le_bytes(q)
    })
}

/// What a replay stores and how its ring is laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReplayShape {
    pub kind: FrameKind,
    /// Transitions kept.
    pub capacity: usize,
    /// Frames per observation.
    pub stack: usize,
    pub action_dim: usize,
    /// Agent steps per episode (each reset stores one more frame).
    pub episode_len: usize,
}

impl ReplayShape {
    /// The ring's length in frames (see [`Replay::ring_frames`]).
    pub fn ring_frames(&self) -> usize {
        Replay::ring_frames(self.capacity, self.stack, self.episode_len)
    }

    /// The frames a run that stores `transitions` transitions writes (see
    /// [`Replay::frames_for`]).
    pub fn frames_for(&self, transitions: usize) -> usize {
        Replay::frames_for(self.capacity, self.stack, self.episode_len, transitions)
    }
}

/// What one stored observation is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameKind {
    /// `bytes` per frame (3 x 100 x 100), stored as u32 words.
    Pixels { bytes: usize },
    /// A state vector of `dim` f32.
    State { dim: usize },
}

impl FrameKind {
    /// Words (u32 or f32) per stored frame.
    pub fn words(&self) -> usize {
        match *self {
            FrameKind::Pixels { bytes } => bytes.div_ceil(4),
            FrameKind::State { dim } => dim,
        }
    }
}

pub use crate::env::Frame;

pub struct Replay {
    pub kind: FrameKind,
    pub capacity: usize,
    pub stack: usize,
    pub action_dim: usize,
    /// The frame ring in chunks, each its own buffer (see `FrameChunks`): chunk `c` holds frames
    /// `c * per_chunk ..`, every chunk full but the last. State rows are one chunk.
    pub chunks: Vec<View>,
    pub per_chunk: usize,
    /// Frames the chunks hold: what this run will write, at most `frame_cap`.
    pub allocated_frames: usize,
    /// The ring's length in frames (from the capacity; the ids wrap at it).
    pub frame_cap: usize,
    /// `capacity x (stack + 1)` frame ids.
    pub table: Buf,
    pub actions: Buf,
    pub rewards: Buf,
    next_frame: usize,
    next_t: usize,
    size: usize,
    /// Frames written at least once (ids `0..filled`): what a checkpoint holds.
    filled: usize,
    /// Frames stored since the run began (serial `s` lives in slot `s % frame_cap`).
    written: u64,
    /// The frame segments on disk that cover the ring, and the serial the last one ends at.
    segments: Vec<(u64, u64)>,
    saved_upto: u64,
    /// Frame ids of the current observation's stack, oldest first.
    stack_ids: Vec<u32>,
    words: Vec<u32>,
}

/// `PCR_REPLAY_CHUNK_MIB`: a chunk size below the device's limits (tests force small chunks).
fn chunk_mib_override() -> Result<Option<u64>> {
    match std::env::var("PCR_REPLAY_CHUNK_MIB") {
        Err(_) => Ok(None),
        Ok(v) => match v.parse::<u64>() {
            Ok(m) if m >= 1 => Ok(Some(m)),
            _ => Err(Error::Config(format!(
                "PCR_REPLAY_CHUNK_MIB={v}: expected a whole number of MiB, at least 1 (or unset it)"
            ))),
        },
    }
}

impl Replay {
    /// The ring's length in frames for `capacity` transitions: the live transitions span at most
    /// capacity + (episodes they cover) frames, plus the older frames the oldest one's stack
    /// reaches back to. `episode_len`: agent steps per episode (one extra frame per reset).
    pub fn ring_frames(capacity: usize, stack: usize, episode_len: usize) -> usize {
        capacity + capacity.div_ceil(episode_len.max(1)) + stack + 2
    }

    /// The frames a run that stores `transitions` transitions from its start writes: one per
    /// transition and one per episode start, at most the ring.
    pub fn frames_for(
        capacity: usize,
        stack: usize,
        episode_len: usize,
        transitions: usize,
    ) -> usize {
        let ring = Self::ring_frames(capacity, stack, episode_len);
        let t = transitions.min(capacity);
        (t + t.div_ceil(episode_len.max(1)) + stack + 2).min(ring)
    }

    /// The frames a checkpoint's replay holds (what `load` needs allocated).
    pub fn checkpoint_frames(ck: &Checkpoint, kind: FrameKind) -> Result<usize> {
        if ck.has("replay.written") {
            return match ck.u64("replay.written")? {
                [_, filled] => Ok(*filled as usize),
                _ => Err(Error::Checkpoint("checkpoint: bad replay.written".into())),
            };
        }
        let len = match kind {
            FrameKind::Pixels { .. } => ck.u32("replay.frames")?.len(),
            FrameKind::State { .. } => ck.f32("replay.frames")?.len(),
        };
        Ok(len / kind.words())
    }

    /// A replay whose frame ring is allocated whole (tests and benches).
    pub fn new<B: Backend>(b: &mut B, shape: ReplayShape) -> Result<Self> {
        Self::with_frames(b, shape, shape.ring_frames(), None)
    }

    /// A replay whose ring (and so capacity semantics and frame ids) is that of `capacity`, with
    /// device memory for its first `frames` frames only (at least one): a run allocates what it
    /// will write ([`Replay::frames_for`]), so a short run of a large capacity takes little.
    /// Pixel chunks are as large as the device binds, or `chunk_bytes` (else
    /// `PCR_REPLAY_CHUNK_MIB`) where that is smaller.
    pub fn with_frames<B: Backend>(
        b: &mut B,
        shape: ReplayShape,
        frames: usize,
        chunk_bytes: Option<u64>,
    ) -> Result<Self> {
        let ReplayShape {
            kind,
            capacity,
            stack,
            action_dim,
            episode_len,
        } = shape;
        let frame_cap = Self::ring_frames(capacity, stack, episode_len);
        let allocated = frames.clamp(1, frame_cap);
        let frame_bytes = 4 * kind.words() as u64;
        let (dtype, per_chunk) = match kind {
            FrameKind::Pixels { .. } => {
                let limit = b.max_binding_bytes();
                let asked = match chunk_bytes {
                    Some(c) => Some(c),
                    None => chunk_mib_override()?.map(|m| m << 20),
                };
                let want = asked.map_or(limit, |c| c.min(limit));
                // Buffers are rounded up to 16 bytes; keep that inside the limit.
                let per_chunk = (want.saturating_sub(15) / frame_bytes) as usize;
                if per_chunk == 0 {
                    return Err(Error::Train(format!(
                        "a {frame_bytes}-byte frame does not fit in a chunk of {want} bytes (the device's largest binding, or PCR_REPLAY_CHUNK_MIB); raise PCR_REPLAY_CHUNK_MIB or use another adapter"
                    )));
                }
                (DType::U32, per_chunk.min(u32::MAX as usize))
            }
            FrameKind::State { .. } => (DType::F32, allocated),
        };
        let n_chunks = allocated.div_ceil(per_chunk);
        let mut chunks = Vec::with_capacity(n_chunks);
        for c in 0..n_chunks {
            let n = per_chunk.min(allocated - c * per_chunk);
            let buf = b.alloc(n * kind.words(), dtype).map_err(|e| {
                Error::Train(format!(
                    "the replay's {allocated} frames ({} MiB in {n_chunks} chunks of at most {per_chunk} frames) do not fit ({e}); lower replay_capacity or env_steps",
                    (allocated as u64 * frame_bytes) >> 20
                ))
            })?;
            chunks.push(buf.view());
        }
        let table = b.alloc(capacity * (stack + 1), DType::U32)?;
        b.write_u32(table.view(), &vec![0; capacity * (stack + 1)])?;
        let actions = b.zeros(capacity * action_dim)?;
        let rewards = b.zeros(capacity)?;
        Ok(Self {
            kind,
            capacity,
            stack,
            action_dim,
            chunks,
            per_chunk,
            allocated_frames: allocated,
            frame_cap,
            table,
            actions,
            rewards,
            next_frame: 0,
            next_t: 0,
            size: 0,
            filled: 0,
            written: 0,
            segments: Vec::new(),
            saved_upto: 0,
            stack_ids: Vec::new(),
            words: Vec::new(),
        })
    }

    /// The frame store, as `augment` reads it.
    pub fn frames(&self) -> FrameChunks<'_> {
        FrameChunks {
            chunks: &self.chunks,
            per_chunk: self.per_chunk,
        }
    }

    /// Where frame `id` lives: its chunk's view of it.
    fn frame_view(&self, id: usize) -> View {
        let w = self.kind.words();
        self.chunks[id / self.per_chunk].slice((id % self.per_chunk) * w, w)
    }

    /// Transitions stored (at most `capacity`).
    pub fn size(&self) -> usize {
        self.size
    }

    fn put_frame<B: Backend>(&mut self, b: &mut B, f: Frame) -> Result<u32> {
        let id = self.next_frame;
        if id >= self.allocated_frames {
            return Err(Error::Train(format!(
                "replay: frame {id} is past the {} frames allocated for this run (sized at start from env_steps); this is a bug, please report it",
                self.allocated_frames
            )));
        }
        let dst = self.frame_view(id);
        match (f, self.kind) {
            (Frame::Pixels(px), FrameKind::Pixels { bytes }) if px.len() == bytes => {
                self.words.clear();
                self.words.extend(pack_frame(px));
                b.write_u32(dst, &self.words)?;
            }
            (Frame::State(s), FrameKind::State { dim }) if s.len() == dim => b.write(dst, s)?,
            (f, k) => {
                return Err(Error::Train(format!(
                    "replay: a {} observation for a store of {k:?}",
                    match f {
                        Frame::Pixels(p) => format!("{}-byte pixel", p.len()),
                        Frame::State(s) => format!("{}-value state", s.len()),
                    }
                )))
            }
        }
        self.next_frame = (self.next_frame + 1) % self.frame_cap;
        self.filled = self.filled.max(id + 1);
        self.written += 1;
        Ok(id as u32)
    }

    /// The first observation of an episode: its frame fills the whole stack.
    pub fn start_episode<B: Backend>(&mut self, b: &mut B, first: Frame) -> Result<()> {
        let id = self.put_frame(b, first)?;
        self.stack_ids = vec![id; self.stack];
        Ok(())
    }

    /// One transition from the current observation: `action`, `reward`, and the newest frame of
    /// the next observation.
    pub fn push<B: Backend>(
        &mut self,
        b: &mut B,
        action: &[f32],
        reward: f32,
        next: Frame,
    ) -> Result<()> {
        if self.stack_ids.is_empty() {
            return Err(Error::Train("replay: push before start_episode".into()));
        }
        if action.len() != self.action_dim {
            return Err(Error::Train(format!(
                "replay: action has {} values, expected {}",
                action.len(),
                self.action_dim
            )));
        }
        let id = self.put_frame(b, next)?;
        let t = self.next_t;
        let mut row = self.stack_ids.clone();
        row.push(id);
        let s1 = self.stack + 1;
        b.write_u32(self.table.slice(t * s1, s1), &row)?;
        b.write(
            self.actions.slice(t * self.action_dim, self.action_dim),
            action,
        )?;
        b.write(self.rewards.slice(t, 1), &[reward])?;
        self.stack_ids.remove(0);
        self.stack_ids.push(id);
        self.next_t = (t + 1) % self.capacity;
        self.size = (self.size + 1).min(self.capacity);
        Ok(())
    }

    /// Frame slots `first..first + n` (no wrap: `first + n <= frame_cap`), chunk by chunk: (the
    /// chunk's view of them, their offset in words from slot `first`). The one walk over the
    /// chunks, for saving, loading and the segments alike.
    pub(super) fn slot_views(&self, first: usize, n: usize) -> Vec<(View, usize)> {
        let w = self.kind.words();
        let mut out = Vec::new();
        let mut k = 0;
        while k < n {
            let at = first + k;
            let (c, off) = (at / self.per_chunk, at % self.per_chunk);
            let m = (n - k).min(self.per_chunk - off);
            out.push((self.chunks[c].slice(off * w, m * w), k * w));
            k += m;
        }
        out
    }

    /// The frames written so far (ids `0..filled`), across chunks, as one run of words.
    fn read_frames<T>(&self, mut read: impl FnMut(View) -> Result<Vec<T>>) -> Result<Vec<T>> {
        let mut all = Vec::new();
        for (v, _) in self.slot_views(0, self.filled) {
            all.extend(read(v)?);
        }
        Ok(all)
    }

    /// Everything, into `ck` under `replay.*` (the device buffers are read back). Only the frames
    /// written so far are saved, as one tensor whatever the chunking, so a checkpoint loads under
    /// another chunk size.
    pub fn save<B: Backend>(&self, b: &mut B, ck: &mut Checkpoint) -> Result<()> {
        match self.kind {
            FrameKind::Pixels { .. } => {
                ck.put_u32("replay.frames", self.read_frames(|v| b.read_u32(v))?)
            }
            FrameKind::State { .. } => {
                ck.put_f32("replay.frames", self.read_frames(|v| b.read(v))?)
            }
        }
        self.save_rest(b, ck)
    }

    /// Everything but the frames: the table, actions, rewards and ring positions.
    fn save_rest<B: Backend>(&self, b: &mut B, ck: &mut Checkpoint) -> Result<()> {
        ck.put_u32("replay.table", b.read_u32(self.table.view())?);
        ck.put_f32("replay.actions", b.read(self.actions.view())?);
        ck.put_f32("replay.rewards", b.read(self.rewards.view())?);
        ck.put_u32("replay.stack_ids", self.stack_ids.clone());
        ck.put_u64(
            "replay.pos",
            vec![self.next_frame as u64, self.next_t as u64, self.size as u64],
        );
        Ok(())
    }

    /// The inverse of [`Replay::save`] or [`Replay::save_segments`] (whose segments lie in
    /// `run_dir`'s checkpoints folder), into a replay built with the same shape whose chunks hold
    /// at least the checkpoint's frames ([`Replay::checkpoint_frames`]).
    pub fn load<B: Backend>(&mut self, b: &mut B, ck: &Checkpoint, run_dir: &Path) -> Result<()> {
        let bad = |what: &str| {
            Error::Checkpoint(format!(
                "checkpoint: replay {what} does not match this run's shape"
            ))
        };
        let w = self.kind.words();
        let frames = match ck.has("replay.frames") {
            true => FrameData::take(ck, "replay.frames", self.kind)?,
            false => self.load_segments(ck, run_dir)?,
        };
        let len = frames.len();
        if len % w != 0 || len / w > self.frame_cap {
            return Err(bad("frames"));
        }
        let filled = len / w;
        if filled > self.allocated_frames {
            return Err(Error::Checkpoint(format!(
                "checkpoint: the replay holds {filled} frames, more than the {} allocated (size the replay with Replay::checkpoint_frames)",
                self.allocated_frames
            )));
        }
        let t = ck.u32("replay.table")?;
        let a = ck.f32("replay.actions")?;
        let r = ck.f32("replay.rewards")?;
        let ids = ck.u32("replay.stack_ids")?;
        let pos = ck.u64("replay.pos")?;
        if t.len() != self.table.len()
            || a.len() != self.actions.len()
            || r.len() != self.rewards.len()
            || pos.len() != 3
            || !(ids.is_empty() || ids.len() == self.stack)
            || ids.iter().any(|&i| i as usize >= filled)
        {
            return Err(bad("table"));
        }
        for (v, at) in self.slot_views(0, filled) {
            frames.write_to(b, v, at)?;
        }
        b.write_u32(self.table.view(), t)?;
        b.write(self.actions.view(), a)?;
        b.write(self.rewards.view(), r)?;
        self.stack_ids = ids.to_vec();
        self.next_frame = pos[0] as usize % self.frame_cap;
        self.next_t = pos[1] as usize % self.capacity;
        self.size = (pos[2] as usize).min(self.capacity);
        self.filled = filled;
        if ck.has("replay.frames") {
            // The format before segments kept no serial count: one consistent with the ring
            // (serial s in slot s % frame_cap); the next save writes a segment of the whole ring.
            self.written = match filled < self.frame_cap {
                true => self.next_frame as u64,
                false => (self.frame_cap + self.next_frame) as u64,
            };
            (self.segments, self.saved_upto) = (Vec::new(), 0);
        }
        Ok(())
    }
}
