//! The format round trip, corruption anywhere, the folder's listing and pruning.
use super::*;

/// A fresh folder (one per tag) under the tests' temp folder, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        Self(crate::test_dirs::tmp_dir(&format!("ckpt-{tag}")))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn sample() -> Checkpoint {
    let mut c = Checkpoint::new();
    c.put_f32("actor.w", vec![1.5, -2.25, f32::MIN_POSITIVE, 3.0e7]);
    c.put_u32("rng", vec![7, u32::MAX, 0]);
    c.put_u8("replay.obs", (0..=255u8).cycle().take(1001).collect());
    c.put_u64("replay.step", vec![u64::MAX, 1 << 40, 3]);
    c.put_f32("empty", vec![]);
    c.set_meta("env_step", 12345u64);
    c.set_meta("task", "cheetah-run");
    c.set_meta("lr", 3e-4f64);
    c
}

fn assert_corrupt(r: Result<Checkpoint>, what: &str) {
    match r {
        Err(Error::CorruptCheckpoint(m)) => {
            assert!(m.contains("corrupt checkpoint"), "{what}: {m}");
            assert!(m.contains("delete it"), "{what}: {m}");
            assert!(!m.contains('\n'), "{what}: {m}");
        }
        other => panic!("{what}: expected a corrupt-checkpoint error, got {other:?}"),
    }
}

#[test]
fn roundtrip_every_dtype_and_meta() {
    let d = TempDir::new("roundtrip");
    let c = sample();
    let p = c.save(&d.0, 12345, 3).unwrap();
    assert_eq!(p, d.0.join("checkpoints/step-0000012345.safetensors"));
    let back = Checkpoint::load(&p).unwrap();
    assert_eq!(back, c);
    assert_eq!(
        back.f32("actor.w").unwrap(),
        &[1.5, -2.25, f32::MIN_POSITIVE, 3.0e7]
    );
    assert_eq!(back.u32("rng").unwrap(), &[7, u32::MAX, 0]);
    assert_eq!(back.u8("replay.obs").unwrap().len(), 1001);
    assert_eq!(back.u64("replay.step").unwrap(), &[u64::MAX, 1 << 40, 3]);
    assert!(back.f32("empty").unwrap().is_empty());
    assert_eq!(back.meta("task").unwrap(), "cheetah-run");
    assert_eq!(back.meta_parse::<u64>("env_step").unwrap(), 12345);
    assert_eq!(back.meta_parse::<f64>("lr").unwrap(), 3e-4);
    // Reserved keys are not handed back.
    assert!(back.meta.keys().all(|k| !k.starts_with("__")));
    // The file is plain safetensors.
    let bytes = std::fs::read(&p).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let v = st.tensor("replay.step").unwrap();
    assert_eq!(v.dtype(), Dtype::U64);
    assert_eq!(v.shape(), &[3]);
    let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let md = md.metadata().clone().unwrap();
    assert_eq!(md["__format"], FORMAT);
    assert!(
        md["__checksum:rng"].starts_with("U32 3 crc32:"),
        "{}",
        md["__checksum:rng"]
    );
}

#[test]
fn accessor_errors_name_the_tensor_and_dtype() {
    let c = sample();
    match c.f32("critic.q1.w") {
        Err(Error::Checkpoint(m)) => assert!(m.contains("'critic.q1.w'"), "{m}"),
        other => panic!("{other:?}"),
    }
    match c.u8("actor.w") {
        Err(Error::Checkpoint(m)) => {
            assert!(
                m.contains("'actor.w'") && m.contains("F32") && m.contains("U8"),
                "{m}"
            )
        }
        other => panic!("{other:?}"),
    }
    match c.meta("missing") {
        Err(Error::Checkpoint(m)) => assert!(m.contains("'missing'"), "{m}"),
        other => panic!("{other:?}"),
    }
    match c.meta_parse::<u64>("task") {
        Err(Error::Checkpoint(m)) => assert!(m.contains("'task'") && m.contains("u64"), "{m}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn reserved_names_are_refused() {
    let d = TempDir::new("reserved");
    let mut c = sample();
    c.set_meta("__format", "x");
    assert!(matches!(c.save(&d.0, 1, 1), Err(Error::Checkpoint(_))));
    let mut c = sample();
    c.put_u8("__metadata__", vec![1]);
    assert!(matches!(c.save(&d.0, 1, 1), Err(Error::Checkpoint(_))));
}

#[test]
fn latest_picks_the_highest_step_and_ignores_other_names() {
    let d = TempDir::new("latest");
    assert_eq!(latest(&d.0).unwrap(), None);
    let c = sample();
    c.save(&d.0, 900, 10).unwrap();
    let best = c.save(&d.0, 10_000, 10).unwrap();
    c.save(&d.0, 5_000, 10).unwrap();
    let dir = d.0.join("checkpoints");
    for junk in [
        ".step-0000099999.safetensors.tmp-1-0",
        "step-0000099999.safetensors.bak",
        "step-x.safetensors",
        "step-.safetensors",
        "notes.txt",
        "step-99999999999999999999999.safetensors",
    ] {
        std::fs::write(dir.join(junk), b"junk").unwrap();
    }
    assert_eq!(latest(&d.0).unwrap(), Some(best.clone()));
    // A shorter (unpadded) valid name still sorts by number.
    std::fs::write(dir.join("step-20000.safetensors"), b"").unwrap();
    assert_eq!(
        latest(&d.0).unwrap(),
        Some(dir.join("step-20000.safetensors"))
    );
}

#[test]
fn keep_prunes_old_checkpoints_and_stale_temps() {
    let d = TempDir::new("keep");
    let c = sample();
    let dir = d.0.join("checkpoints");
    std::fs::create_dir(&dir).unwrap();
    let stale = dir.join(".step-0000000007.safetensors.tmp-4242-0");
    std::fs::write(&stale, b"half").unwrap();
    for step in [1u64, 2, 3, 4, 5] {
        c.save(&d.0, step * 100, 2).unwrap();
    }
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["step-0000000400.safetensors", "step-0000000500.safetensors"]
    );
    // keep = 1 with a higher-numbered file present: the file just written survives.
    let p = c.save(&d.0, 450, 1).unwrap();
    assert!(p.exists());
    assert!(dir.join("step-0000000500.safetensors").exists());
    assert!(!dir.join("step-0000000400.safetensors").exists());
    assert!(matches!(c.save(&d.0, 600, 0), Err(Error::Checkpoint(_))));
}

#[test]
fn truncated_file_is_corrupt() {
    let d = TempDir::new("trunc");
    let p = sample().save(&d.0, 1, 1).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    for cut in [0, 4, 8, 20, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        assert_corrupt(Checkpoint::load(&p), &format!("cut at {cut}"));
    }
    let mut longer = bytes.clone();
    longer.push(0);
    std::fs::write(&p, &longer).unwrap();
    assert_corrupt(Checkpoint::load(&p), "one byte too many");
}

#[test]
fn a_flipped_byte_anywhere_is_detected() {
    let d = TempDir::new("flip");
    let p = sample().save(&d.0, 1, 1).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    // One byte in the data of each tensor, and the last byte of the file.
    let data = 8 + n;
    let mut spots = vec![data, data + 3, bytes.len() - 1];
    // A digit of a checksum, a letter of a tensor name, a letter of a metadata value.
    spots.push(8 + header.find("crc32:").unwrap() + 7);
    spots.push(8 + header.find("replay.obs").unwrap() + 2);
    spots.push(8 + header.find("cheetah-run").unwrap() + 1);
    for at in spots {
        let mut b = bytes.clone();
        b[at] ^= 0x01;
        std::fs::write(&p, &b).unwrap();
        assert_corrupt(Checkpoint::load(&p), &format!("flip at {at}"));
    }
    // Every single byte of the data section.
    for at in data..bytes.len() {
        let mut b = bytes.clone();
        b[at] ^= 0x80;
        std::fs::write(&p, &b).unwrap();
        assert!(Checkpoint::load(&p).is_err(), "flip at {at} went unnoticed");
    }
    std::fs::write(&p, &bytes).unwrap();
    assert_eq!(Checkpoint::load(&p).unwrap(), sample());
}

#[test]
fn missing_file_is_an_error_naming_it() {
    let d = TempDir::new("missing");
    let p = d.0.join("checkpoints/step-0000000001.safetensors");
    match Checkpoint::load(&p) {
        Err(Error::Checkpoint(m)) => assert!(m.contains("step-0000000001"), "{m}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn save_into_a_missing_or_unwritable_dir_is_an_error() {
    let d = TempDir::new("nodir");
    let c = sample();
    assert!(matches!(
        c.save(&d.0.join("absent"), 1, 1),
        Err(Error::Checkpoint(_))
    ));
    let file = d.0.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    assert!(matches!(c.save(&file, 1, 1), Err(Error::Checkpoint(_))));
    // `checkpoints` exists but is a file.
    let run = d.0.join("run");
    std::fs::create_dir(&run).unwrap();
    std::fs::write(run.join("checkpoints"), b"x").unwrap();
    assert!(matches!(c.save(&run, 1, 1), Err(Error::Checkpoint(_))));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let ro = d.0.join("ro");
        std::fs::create_dir_all(ro.join("checkpoints")).unwrap();
        std::fs::set_permissions(
            ro.join("checkpoints"),
            std::fs::Permissions::from_mode(0o555),
        )
        .unwrap();
        // Root ignores permissions: only check where a write really fails.
        let probe = ro.join("checkpoints/probe");
        if std::fs::write(&probe, b"x").is_err() {
            assert!(matches!(c.save(&ro, 1, 1), Err(Error::Checkpoint(_))));
            let names: Vec<_> = std::fs::read_dir(ro.join("checkpoints")).unwrap().collect();
            assert!(names.is_empty());
        }
        std::fs::set_permissions(
            ro.join("checkpoints"),
            std::fs::Permissions::from_mode(0o755),
        )
        .unwrap();
    }
}
