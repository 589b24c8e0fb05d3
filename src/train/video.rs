//! Evaluation videos: the first episode of an evaluation as a GIF in `DIR/videos`.
use super::*;

/// The folder of a run directory that holds the evaluation videos (`eval_video`).
pub const VIDEOS_DIR: &str = "videos";

/// A GIF of the first episode of an evaluation, from the run's camera: the frames the agent saw (pixel runs, at
/// the run's side), or rendered at the paper's side (state runs). Rendering reads the physics and
/// changes nothing of it, so recording leaves the episodes' numbers as they are.
pub struct EpisodeGif {
    pub(super) gif: crate::media::Gif,
    pub(super) renderer: Option<crate::env::pixels::Renderer>,
    pub(super) side: usize,
    pub(super) hwc: Vec<u8>,
    pub(super) frames: usize,
    /// The first episode's: its reset and each agent step.
    pub(super) max_frames: usize,
}

impl EpisodeGif {
    pub fn new(cfg: &Config, env: &RunEnv) -> Result<Self> {
        let (renderer, side) = match env {
            RunEnv::State(s) => {
                let r = crate::env::pixels::Renderer::with_camera(
                    s.env.physics(),
                    IMAGE_SIZE,
                    IMAGE_SIZE,
                    cfg.camera,
                )?;
                (Some(r), IMAGE_SIZE)
            }
            RunEnv::Pixels(p) => (None, p.size()),
        };
        let e = env.inner();
        let dt = e.physics().m().opt.timestep * e.n_sub_steps() as f64 * cfg.action_repeat as f64;
        let delay = crate::media::Gif::delay_for(dt);
        Ok(Self {
            gif: crate::media::Gif::new(side, side, delay)?,
            renderer,
            side,
            hwc: vec![0; 3 * side * side],
            frames: 0,
            max_frames: episode_len(cfg) + 1,
        })
    }

    /// Adds `env`'s current frame while the first episode lasts.
    pub fn push(&mut self, env: &mut RunEnv) -> Result<()> {
        if self.frames >= self.max_frames {
            return Ok(());
        }
        self.frames += 1;
        match env {
            RunEnv::Pixels(p) => {
                let o = p.observation();
                let chw = &o[o.len() - p.frame_len()..];
                let plane = self.side * self.side;
                for (i, px) in self.hwc.chunks_exact_mut(3).enumerate() {
                    for (c, v) in px.iter_mut().enumerate() {
                        *v = chw[c * plane + i];
                    }
                }
                self.gif.push_hwc(&self.hwc)
            }
            RunEnv::State(s) => {
                let r = self.renderer.as_mut().expect("state runs render");
                let hwc = r.render_hwc(s.env.physics_mut())?;
                self.gif.push_hwc(hwc)
            }
        }
    }

    /// Writes the GIF to `path` atomically (creating its folder).
    pub fn write(self, path: &Path) -> Result<()> {
        let io = |e: std::io::Error| Error::Train(format!("{}: {e}", path.display()));
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        crate::atomic::write_atomic(path, &self.gif.finish()?).map_err(io)
    }
}
