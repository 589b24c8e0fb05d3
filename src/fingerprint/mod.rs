//! `pcr-gpu fingerprint`: the facts of this machine a run's bits can depend on (CPU, caches, C
//! library, MuJoCo) and a digest of each part of the computation on fixed inputs, so that two
//! machines can be compared part by part (docs/reproducibility.md).
//!
//! A digest is CRC-64/XZ over the little-endian bytes of a part's outputs: equal digests mean
//! equal bits (up to a 2^-64 chance), and one differing part names where two runs will part.
use crate::agent::{Agent, Frame};
use crate::backend::cpu::linear::matmul;
use crate::backend::{MatmulShape, Ops};
use crate::config::Variant;
use crate::env::{Env, PixelEnv};
use crate::{Error, Result};
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

mod host;
pub use host::{Cache, Host};

/// The parts `pcr-gpu fingerprint` can digest, in the order it runs them.
pub const PARTS: [&str; 5] = ["libm", "matmul", "physics", "render", "update"];

/// A host and its digests (part name -> 16 hex digits), in the order computed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fingerprint {
    pub host: Host,
    pub digests: serde_json::Map<String, serde_json::Value>,
}

/// CRC-64/XZ of `bytes`, as 16 hex digits.
pub fn digest(bytes: &[u8]) -> String {
    const CRC: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);
    format!("{:016x}", CRC.checksum(bytes))
}

fn digest_f32(v: &[f32]) -> String {
    digest(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

fn digest_f64(v: &[f64]) -> String {
    digest(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>())
}

/// `n` points evenly spaced over `[lo, hi]`.
fn grid(n: usize, lo: f64, hi: f64) -> impl Iterator<Item = f64> {
    (0..n).map(move |i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
}

/// The C library's (or the platform's) float functions the kernels and the tasks call, each on
/// 65,536 points of its domain: `libm.f32.NAME` and `libm.f64.NAME`.
pub fn libm_digests() -> Vec<(String, String)> {
    const N: usize = 1 << 16;
    type F32 = fn(f32) -> f32;
    type F64 = fn(f64) -> f64;
    let f32s: [(&str, F32, f64, f64); 7] = [
        ("exp", f32::exp, -30.0, 30.0),
        ("ln", f32::ln, 1e-6, 1e4),
        ("ln_1p", f32::ln_1p, -0.999, 100.0),
        ("tanh", f32::tanh, -12.0, 12.0),
        ("cos", f32::cos, -10.0, 10.0),
        ("sqrt", f32::sqrt, 0.0, 1e4),
        ("powf", |x| x.powf(0.75), 0.0, 1e3),
    ];
    let f64s: [(&str, F64, f64, f64); 8] = [
        ("exp", f64::exp, -30.0, 30.0),
        ("ln", f64::ln, 1e-6, 1e4),
        ("ln_1p", f64::ln_1p, -0.999, 100.0),
        ("tanh", f64::tanh, -12.0, 12.0),
        ("cos", f64::cos, -10.0, 10.0),
        ("sin", f64::sin, -10.0, 10.0),
        ("cosh", f64::cosh, -10.0, 10.0),
        ("acos", f64::acos, -1.0, 1.0),
    ];
    let mut out = Vec::new();
    for (name, f, lo, hi) in f32s {
        let v: Vec<f32> = grid(N, lo, hi).map(|x| f(x as f32)).collect();
        out.push((format!("libm.f32.{name}"), digest_f32(&v)));
    }
    for (name, f, lo, hi) in f64s {
        let v: Vec<f64> = grid(N, lo, hi).map(f).collect();
        out.push((format!("libm.f64.{name}"), digest_f64(&v)));
    }
    out
}

/// The CPU backend's matmul on each path it or the `gemm` crate takes (named by
/// `m x k x n`, `t` marking a transposed operand), on uniform inputs from a fixed seed.
pub fn matmul_digests() -> Vec<(String, String)> {
    // (m, k, n, trans_a, trans_b, what it exercises)
    let shapes = [
        (8, 512, 8, false, true, "dot-product kernel (m n <= 256)"),
        (128, 1024, 1, false, false, "matrix-vector (the Q head)"),
        (
            32,
            2048,
            64,
            false,
            false,
            "small m and n, k blocked at 512",
        ),
        (128, 1024, 1024, false, false, "blocked by the caches"),
        (
            8,
            1024,
            1024,
            false,
            true,
            "a hidden layer's forward at a small batch",
        ),
        (
            128,
            20000,
            50,
            false,
            false,
            "deep: the encoder's fc, split over k",
        ),
        (20000, 128, 50, true, false, "the fc's weight gradient"),
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(20261224);
    shapes
        .iter()
        .map(|&(m, k, n, trans_a, trans_b, _)| {
            let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut c = vec![0f32; m * n];
            let s = MatmulShape {
                m,
                n,
                k,
                trans_a,
                trans_b,
            };
            matmul(&a, &b, None, &mut c, s, false);
            let t = |on: bool| if on { "t" } else { "" };
            (
                format!("matmul.{m}x{k}{}x{n}{}", t(trans_a), t(trans_b)),
                digest_f32(&c),
            )
        })
        .collect()
}

/// A fixed action sequence for `dim` actuators: smooth, covering the range, different per axis.
fn action(t: usize, dim: usize) -> Vec<f64> {
    (0..dim)
        .map(|i| (0.05 * t as f64 + i as f64).sin())
        .collect()
}

/// MuJoCo's physics and the tasks' rewards: the observations and rewards of 1,000 control steps
/// of a fixed action sequence on cartpole-swingup and cheetah-run (seed 1).
pub fn physics_digests() -> Result<Vec<(String, String)>> {
    ["cartpole-swingup", "cheetah-run"]
        .iter()
        .map(|&task| {
            let mut env = Env::new(task, 1)?;
            env.reset()?;
            let mut v = Vec::new();
            for t in 0..1000 {
                let ts = env.step(&action(t, env.action_dim()))?;
                v.extend_from_slice(env.observation());
                v.push(ts.reward.unwrap_or(0.0));
                if ts.last {
                    break;
                }
            }
            Ok((format!("physics.{task}"), digest_f64(&v)))
        })
        .collect()
}

/// The offscreen renderer (EGL: Mesa's llvmpipe here): cartpole-swingup's frames (seed 1, action
/// repeat 8) after a reset and four steps, at the sides the runs render (64, 80; the paper's 84
/// and its 100).
pub fn render_digests() -> Result<Vec<(String, String)>> {
    [64usize, 80, 84, 100]
        .iter()
        .map(|&size| {
            let mut env = PixelEnv::new("cartpole-swingup", 1, 8, size)?;
            let mut v = env.reset()?.to_vec();
            for t in 0..4 {
                let a: Vec<f32> = action(t, env.action_dim())
                    .iter()
                    .map(|&x| x as f32)
                    .collect();
                env.step(&a)?;
                v.extend_from_slice(env.observation());
            }
            Ok((format!("render.cartpole-swingup.{size}"), digest(&v)))
        })
        .collect()
}

/// Two complete updates of each variant's agent at the runs' shapes (batch `batch`, 64-pixel
/// encoder input, one action) on a replay of random frames: the parameters of every network after
/// (`update.V.bB`), and then its deterministic and sampled action for one fixed observation (`act.V`).
pub fn update_digests<B: Ops>(b: &mut B, batch: usize) -> Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for &v in Variant::all() {
        let cfg = crate::bench_update::bench_config(v, batch, 64, 1)?;
        let render = match cfg.obs {
            crate::agent::ObsSpec::Pixels { image, .. } => image,
            crate::agent::ObsSpec::State { .. } => unreachable!("a pixel agent"),
        };
        let replay = crate::bench_update::random_replay(b, &cfg, 2 * batch, 7)?;
        let mut agent = Agent::new(b, cfg)?;
        for step in 0..2 {
            agent.update(b, &replay, step)?;
        }
        let mut params = Vec::new();
        for (_, set) in agent.param_sets() {
            params.extend(b.read(set.params.view())?);
        }
        out.push((format!("update.{}.b{batch}", v.name()), digest_f32(&params)));
        // Acting is a batch of one: other matmul paths than the update's.
        let obs: Vec<u8> = (0..agent.cfg.obs.stack() * 3 * render * render)
            .map(|i| (i * 7 % 251) as u8)
            .collect();
        let mut acts = agent.act(b, Frame::Pixels(&obs), true, 0)?;
        acts.extend(agent.act(b, Frame::Pixels(&obs), false, 1)?);
        out.push((format!("act.{}", v.name()), digest_f32(&acts)));
    }
    Ok(out)
}

/// This host and the digests of `parts` (names from [`PARTS`]), update digests on `b`.
pub fn fingerprint<B: Ops>(b: &mut B, parts: &[String], batch: usize) -> Result<Fingerprint> {
    if let Some(bad) = parts.iter().find(|p| !PARTS.contains(&p.as_str())) {
        return Err(Error::Config(format!(
            "unknown part {bad:?}: choose from {}",
            PARTS.join(", ")
        )));
    }
    let mut digests = serde_json::Map::new();
    for part in PARTS.iter().filter(|p| parts.iter().any(|q| q == *p)) {
        let d = match *part {
            "libm" => libm_digests(),
            "matmul" => matmul_digests(),
            "physics" => physics_digests()?,
            "render" => render_digests()?,
            _ => update_digests(b, batch)?,
        };
        digests.extend(d.into_iter().map(|(k, v)| (k, v.into())));
    }
    Ok(Fingerprint {
        host: Host::detect(),
        digests,
    })
}

/// The file of a run directory that records each start and resume's host, one JSON line each.
pub const RUN_HOSTS_FILE: &str = "hosts.jsonl";

/// Appends to `run/hosts.jsonl` the line of a start or resume at `env_step`: the time, this host,
/// and its libm and matmul digests (a tenth of a second; the others cost seconds). One `write`
/// of a whole line in append mode, so a crash leaves the earlier lines whole. Returns the digests
/// in which this machine differs from the one that wrote the line before (none on a start).
pub fn append_host_line(run: &std::path::Path, env_step: u64) -> Result<Vec<String>> {
    use std::io::Write as _;
    let digests: serde_json::Map<_, _> = libm_digests()
        .into_iter()
        .chain(matmul_digests())
        .map(|(k, v)| (k, v.into()))
        .collect();
    let path = run.join(RUN_HOSTS_FILE);
    let before: Option<serde_json::Value> = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| t.lines().rev().find_map(|l| serde_json::from_str(l).ok()));
    let changed = before.map_or_else(Vec::new, |b| {
        digests
            .iter()
            .filter(|(k, v)| b["digests"].get(k.as_str()).is_some_and(|w| w != *v))
            .map(|(k, _)| k.clone())
            .collect()
    });
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let line = serde_json::json!({
        "env_step": env_step,
        "unix_s": unix_s,
        "host": Host::detect(),
        "digests": digests,
    });
    let fail = |e: std::io::Error| Error::Train(format!("{}: {e}", path.display()));
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(fail)?;
    f.write_all(format!("{line}\n").as_bytes()).map_err(fail)?;
    Ok(changed)
}

/// A host fact that differs: its name, ours, theirs (as JSON).
pub type HostDiff = (String, String, String);

/// What differs between `ours` and `theirs`: the host facts, and each digest both hold (name,
/// equal); digests only one holds are left out.
pub fn compare(ours: &Fingerprint, theirs: &Fingerprint) -> (Vec<HostDiff>, Vec<(String, bool)>) {
    let (a, b) = (
        serde_json::to_value(&ours.host).expect("a host serialises"),
        serde_json::to_value(&theirs.host).expect("a host serialises"),
    );
    let mut host = Vec::new();
    if let (Some(a), Some(b)) = (a.as_object(), b.as_object()) {
        for (k, va) in a {
            let vb = b.get(k).cloned().unwrap_or_default();
            if *va != vb {
                host.push((k.clone(), va.to_string(), vb.to_string()));
            }
        }
    }
    let parts = ours
        .digests
        .iter()
        .filter_map(|(k, v)| theirs.digests.get(k).map(|w| (k.clone(), v == w)))
        .collect();
    (host, parts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digest_is_crc64_xz_and_sees_one_bit() {
        // The check value of CRC-64/XZ (the catalogue's "123456789").
        assert_eq!(digest(b"123456789"), "995dc9bbdf1939fa");
        let one = digest_f32(&[1.0, 2.0]);
        let flipped = digest_f32(&[1.0, f32::from_bits(2f32.to_bits() ^ 1)]);
        assert_ne!(one, flipped);
    }

    #[test]
    fn libm_and_matmul_digests_repeat_and_differ_by_part() {
        let (a, b) = (libm_digests(), libm_digests());
        assert_eq!(a, b);
        let mut seen: Vec<&String> = a.iter().map(|(_, d)| d).collect();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), a.len(), "two functions gave one digest: {a:?}");
        assert_eq!(matmul_digests(), matmul_digests());
    }

    /// The reference machine's matmul bits (docs/results/fingerprint-zen5.json, AVX-512), which
    /// any CPU with the same products must give: its blocked kernels at any L1, its lane-summing
    /// ones summed in their AVX-512 order (docs/reproducibility.md).
    #[test]
    fn matmul_digests_equal_the_reference_machines() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/docs/results/fingerprint-zen5.json"
        );
        let fp: Fingerprint =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let ours = matmul_digests();
        assert!(!ours.is_empty());
        for (k, v) in ours {
            assert_eq!(fp.digests[&k], v, "{k}");
        }
    }

    #[test]
    fn host_facts_are_read() {
        let h = Host::detect();
        assert!(!h.arch.is_empty() && h.threads >= 1);
        assert!(h.mujoco.starts_with('3'), "{}", h.mujoco);
        #[cfg(target_os = "linux")]
        assert!(
            h.caches.iter().any(|c| c.level == 1 && c.bytes > 0),
            "{:?}",
            h.caches
        );
    }

    #[test]
    fn a_resume_on_a_machine_that_computes_otherwise_is_named() {
        let dir = crate::test_dirs::tmp_dir("hosts-line");
        std::fs::create_dir_all(&dir).unwrap();
        assert!(append_host_line(&dir, 0).unwrap().is_empty());
        // The same machine again: nothing to say.
        assert!(append_host_line(&dir, 10).unwrap().is_empty());
        // As if the last stretch ran where tanh rounds otherwise.
        let path = dir.join(RUN_HOSTS_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut last: serde_json::Value =
            serde_json::from_str(text.lines().last().unwrap()).unwrap();
        last["digests"]["libm.f32.tanh"] = "0".into();
        std::fs::write(&path, format!("{text}{last}\n")).unwrap();
        assert_eq!(append_host_line(&dir, 20).unwrap(), vec!["libm.f32.tanh"]);
        let lines: Vec<serde_json::Value> = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let steps: Vec<u64> = lines
            .iter()
            .map(|l| l["env_step"].as_u64().unwrap())
            .collect();
        assert_eq!(steps, [0, 10, 10, 20]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn compare_names_what_differs() {
        let mut digests = serde_json::Map::new();
        digests.insert("a".into(), "1".into());
        digests.insert("b".into(), "2".into());
        let ours = Fingerprint {
            host: Host::detect(),
            digests,
        };
        let mut theirs = ours.clone();
        theirs.host.libc = "glibc 0.0".into();
        theirs.digests.insert("b".into(), "3".into());
        theirs.digests.remove("a");
        let (host, parts) = compare(&ours, &theirs);
        assert_eq!(host.len(), 1);
        assert_eq!(host[0].0, "libc");
        assert_eq!(parts, vec![("b".to_string(), false)]);
    }
}
