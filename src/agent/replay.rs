//! The replay buffer, on the device. Each rendered frame is stored once (uint8, four to a word);
//! a transition is a row of `stack + 1` frame ids (obs = the first `stack`, next obs = the last
//! `stack`), its action and its reward, so obs and next obs share storage and a frame shared by
//! three stacks is stored once. State observations are stored the same way as f32 rows with a
//! stack of 1. The host keeps only the ring positions; batches are drawn on the device
//! (`sample_batch`).
use crate::backend::{Backend, Buf, DType};
use crate::checkpoint::Checkpoint;
use crate::error::Error;
use crate::Result;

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

/// One observation to store.
#[derive(Clone, Copy, Debug)]
pub enum Frame<'a> {
    Pixels(&'a [u8]),
    State(&'a [f32]),
}

pub struct Replay {
    pub kind: FrameKind,
    pub capacity: usize,
    pub stack: usize,
    pub action_dim: usize,
    /// Frame ring: `frame_cap` frames of `kind.words()` words.
    pub frames: Buf,
    pub frame_cap: usize,
    /// `capacity x (stack + 1)` frame ids.
    pub table: Buf,
    pub actions: Buf,
    pub rewards: Buf,
    next_frame: usize,
    next_t: usize,
    size: usize,
    /// Frame ids of the current observation's stack, oldest first.
    stack_ids: Vec<u32>,
    words: Vec<u32>,
}

impl Replay {
    /// `episode_len`: agent steps per episode, which bounds how many extra frames the resets
    /// take (one per episode) and so the frame ring's size.
    pub fn new<B: Backend>(
        b: &mut B,
        kind: FrameKind,
        capacity: usize,
        stack: usize,
        action_dim: usize,
        episode_len: usize,
    ) -> Result<Self> {
        // The live transitions span at most capacity + (episodes they cover) frames, plus the
        // older frames the oldest one's stack reaches back to.
        let frame_cap = capacity + capacity.div_ceil(episode_len.max(1)) + stack + 2;
        let dtype = match kind {
            FrameKind::Pixels { .. } => DType::U32,
            FrameKind::State { .. } => DType::F32,
        };
        let frames = b.alloc(frame_cap * kind.words(), dtype).map_err(|e| {
            Error::Train(format!(
                "the replay's {} frames do not fit in one device buffer ({e}); lower replay_capacity",
                frame_cap
            ))
        })?;
        let table = b.alloc(capacity * (stack + 1), DType::U32)?;
        b.write_u32(table.view(), &vec![0; capacity * (stack + 1)])?;
        let actions = b.alloc_f32(capacity * action_dim)?;
        b.fill(actions.view(), 0.0)?;
        let rewards = b.alloc_f32(capacity)?;
        b.fill(rewards.view(), 0.0)?;
        Ok(Self {
            kind,
            capacity,
            stack,
            action_dim,
            frames,
            frame_cap,
            table,
            actions,
            rewards,
            next_frame: 0,
            next_t: 0,
            size: 0,
            stack_ids: Vec::new(),
            words: Vec::new(),
        })
    }

    /// Transitions stored (at most `capacity`).
    pub fn size(&self) -> usize {
        self.size
    }

    fn put_frame<B: Backend>(&mut self, b: &mut B, f: Frame) -> Result<u32> {
        let w = self.kind.words();
        let id = self.next_frame;
        let dst = self.frames.slice(id * w, w);
        match (f, self.kind) {
            (Frame::Pixels(px), FrameKind::Pixels { bytes }) if px.len() == bytes => {
                self.words.clear();
                self.words.extend(px.chunks(4).map(|c| {
                    let mut q = [0u8; 4];
                    q[..c.len()].copy_from_slice(c);
                    u32::from_le_bytes(q)
                }));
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

    /// Everything, into `ck` under `replay.*` (the device buffers are read back).
    pub fn save<B: Backend>(&self, b: &mut B, ck: &mut Checkpoint) -> Result<()> {
        match self.kind {
            FrameKind::Pixels { .. } => {
                ck.put_u32("replay.frames", b.read_u32(self.frames.view())?)
            }
            FrameKind::State { .. } => ck.put_f32("replay.frames", b.read(self.frames.view())?),
        }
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

    /// The inverse of [`Replay::save`], into a replay built with the same shape.
    pub fn load<B: Backend>(&mut self, b: &mut B, ck: &Checkpoint) -> Result<()> {
        let bad = |what: &str| {
            Error::Checkpoint(format!(
                "checkpoint: replay {what} does not match this run's shape"
            ))
        };
        match self.kind {
            FrameKind::Pixels { .. } => {
                let f = ck.u32("replay.frames")?;
                if f.len() != self.frames.len() {
                    return Err(bad("frames"));
                }
                b.write_u32(self.frames.view(), f)?;
            }
            FrameKind::State { .. } => {
                let f = ck.f32("replay.frames")?;
                if f.len() != self.frames.len() {
                    return Err(bad("frames"));
                }
                b.write(self.frames.view(), f)?;
            }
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
        {
            return Err(bad("table"));
        }
        b.write_u32(self.table.view(), t)?;
        b.write(self.actions.view(), a)?;
        b.write(self.rewards.view(), r)?;
        self.stack_ids = ids.to_vec();
        self.next_frame = pos[0] as usize % self.frame_cap;
        self.next_t = pos[1] as usize % self.capacity;
        self.size = (pos[2] as usize).min(self.capacity);
        Ok(())
    }
}
