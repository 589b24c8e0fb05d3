//! The runtime: adapter choice, errors, poisoning.
use crate::common::*;
use pcr_gpu::backend::gpu::{adapters, choose_adapter};
use pcr_gpu::backend::Backend;

#[test]
fn an_adapter_is_found_and_named() {
    assert!(!adapters().is_empty(), "no adapter: run scripts/setup");
    let g = gpu();
    assert!(g.describe().starts_with("gpu:"));
}

#[test]
fn unknown_adapter_name_is_an_error_listing_the_adapters() {
    let e = choose_adapter(Some("no-such-adapter-xyz"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no-such-adapter-xyz") && e.contains("available"),
        "{e}"
    );
}

#[test]
fn fill_writes_every_element_and_views_respect_offsets() {
    let mut g = gpu();
    let b = g.upload(&vec![1.0; 1000]).unwrap();
    g.fill(b.slice(100, 800), f32::NAN).unwrap();
    let v = read(&mut *g, b);
    assert!(v[..100].iter().all(|&x| x == 1.0));
    assert!(v[100..900].iter().all(|x| x.is_nan()));
    assert!(v[900..].iter().all(|&x| x == 1.0));
}

#[test]
fn poisoned_output_fails_the_comparison() {
    // The error measure must reject an unwritten (NaN) element, or poisoning proves nothing.
    let want = vec![1.0, 2.0];
    assert!(rel_err(&[1.0, f64::NAN], &want).is_infinite());
}

/// Past 65535 workgroups of 256 the 1-D kernels spread over a 2-D grid; every element must still be
/// written exactly once (the last one too).
#[test]
fn one_d_kernels_cover_a_two_d_grid() {
    let mut g = gpu();
    let n = 65535 * 256 + 1000;
    let b = g.alloc_f32(n + 1).unwrap();
    g.fill(b.view(), 0.0).unwrap();
    g.fill(b.slice(0, n), 3.0).unwrap();
    let v = read(&mut *g, b);
    assert!(v[..n].iter().all(|&x| x == 3.0));
    assert_eq!(v[n], 0.0, "wrote past the view");
}
