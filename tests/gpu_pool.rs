//! The GPU context's pools: a key is reused only after its handle drops, keys never mix, the
//! idle bytes stay within the cap; and kernel hosts run from several threads at once on one
//! shared context (decode, synthesis, pattern rendering, height), each result the same bytes
//! as the serial one (tolerance: none, the same kernels on the same inputs).

mod common;

use std::sync::{Arc, Barrier};

use gcls::decode::{decode, DecodeConfig, DecodeOutput, Timings};
use gcls::gpu::{size_class, BufferKey, GpuContext, Pool, Poolable};
use gcls::pattern::{Axis, FrameRole, PatternSet, Projector};
use gcls::stack::{CameraInfo, Samples, Stack};
use gcls::synthetic::{generate, AnalyticScene};

use common::Lcg;

/// A stand-in resource: its id tells instances apart.
#[derive(Debug, PartialEq)]
struct Fake(u32);

impl Poolable for Fake {
    /// (label, size class in bytes).
    type Key = (&'static str, u64);
}

/// Takes `key` from `pool`, making a new `Fake` (numbered by `next`) when none is idle.
fn take(
    pool: &Arc<Pool<Fake>>,
    key: (&'static str, u64),
    next: &mut u32,
) -> gcls::gpu::Pooled<Fake> {
    pool.take(key, key.1, || {
        *next += 1;
        Fake(*next)
    })
}

#[test]
fn a_pooled_resource_is_reused_only_after_its_handle_drops() {
    let pool = Pool::<Fake>::new(1 << 20);
    let mut next = 0;
    let a = take(&pool, ("band", 1024), &mut next);
    let b = take(&pool, ("band", 1024), &mut next);
    assert_ne!(
        *a, *b,
        "a second take while the first handle lives gets another resource"
    );
    let id_a = a.0;
    drop(a);
    assert_eq!(pool.idle_count(), 1);
    assert_eq!(pool.idle_bytes(), 1024);
    let c = take(&pool, ("band", 1024), &mut next);
    assert_eq!(c.0, id_a, "the same key after the drop reuses the resource");
    assert_eq!(pool.idle_count(), 0);
    drop((b, c));
    assert_eq!(pool.idle_count(), 2);
    // The one returned last (`c`, the first resource) comes out first.
    let d = take(&pool, ("band", 1024), &mut next);
    assert_eq!(d.0, id_a);
    assert_eq!(next, 2, "no resource was made after the first two");
    d.discard();
    assert_eq!(pool.idle_count(), 1, "a discarded resource is not put back");
}

#[test]
fn different_labels_and_size_classes_never_share_a_resource() {
    let pool = Pool::<Fake>::new(1 << 20);
    let mut next = 0;
    let ids: Vec<u32> = [("band", 1024), ("band", 1088), ("other", 1024)]
        .into_iter()
        .map(|key| {
            let h = take(&pool, key, &mut next);
            h.0
        })
        .collect();
    assert_eq!(ids, [1, 2, 3], "each key made its own resource");
    assert_eq!(pool.idle_count(), 3);
    for (key, id) in [
        (("other", 1024), 3),
        (("band", 1024), 1),
        (("band", 1088), 2),
    ] {
        let h = take(&pool, key, &mut next);
        assert_eq!(h.0, id, "{key:?} reuses its own resource");
        h.discard();
    }
    assert_eq!(next, 3);
}

#[test]
fn the_idle_bytes_stay_within_the_cap() {
    let pool = Pool::<Fake>::new(3000);
    let mut next = 0;
    let held: Vec<_> = (0..4)
        .map(|k| take(&pool, (["a", "b", "c", "d"][k], 1024), &mut next))
        .collect();
    assert_eq!(pool.idle_bytes(), 0, "resources in use do not count");
    drop(held);
    assert_eq!(pool.idle_bytes(), 2048, "two of 1024 bytes fit in 3000");
    assert_eq!(pool.idle_count(), 2);
    // The ones returned longest ago ("a", "b") went first.
    let c = take(&pool, ("c", 1024), &mut next);
    assert_eq!(c.0, 3);
    let a = take(&pool, ("a", 1024), &mut next);
    assert_eq!(
        a.0, 5,
        "'a' was dropped from the pool, so a new one is made"
    );
    drop((a, c));
    let big = take(&pool, ("big", 4096), &mut next);
    drop(big);
    assert_eq!(
        (pool.idle_count(), pool.idle_bytes()),
        (2, 2048),
        "the 4096-byte resource alone exceeds the cap: it is dropped, the others stay"
    );
    pool.set_cap_bytes(0);
    assert_eq!(pool.idle_bytes(), 0);
    assert_eq!(pool.cap_bytes(), 0);
}

#[test]
fn size_classes_round_up_by_at_most_an_eighth() {
    assert_eq!(size_class(0), 4);
    assert_eq!(size_class(5), 8);
    assert_eq!(size_class(1000), 1024);
    assert_eq!(size_class(1025), 1152);
    assert_eq!(size_class(1 << 27), 1 << 27);
    assert_eq!(size_class((1 << 27) + 1), (1 << 27) + (1 << 24));
    let mut r = Lcg(7);
    for _ in 0..10_000 {
        let b = 4 + (r.next() * 2e9) as u64;
        let c = size_class(b);
        assert!(c >= b && c % 4 == 0, "{b} -> {c}");
        assert!(c - b <= b / 8 + 4, "{b} -> {c}: more than an eighth above");
        assert_eq!(size_class(c), c, "a class is its own class ({b} -> {c})");
    }
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn pooled_buffers_and_textures_follow_their_keys_on_a_device() {
    let Some(ctx) = common::gpu() else { return };
    let a = ctx.pooled_storage("gcls.test.pool", 1000);
    assert_eq!(a.size(), 1024, "the size class of 1000 bytes");
    assert_eq!(
        a.key(),
        &BufferKey {
            label: "gcls.test.pool".into(),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
            size_class_bytes: 1024,
        }
    );
    let b = ctx.pooled_storage("gcls.test.pool", 1020);
    assert_ne!(*a, *b, "a live handle's buffer is not handed out again");
    let first = (*a).clone();
    drop(a);
    let c = ctx.pooled_storage("gcls.test.pool", 1010);
    assert_eq!(*c, first, "the same key after the drop reuses the buffer");
    let other_class = ctx.pooled_storage("gcls.test.pool", 1100);
    assert_ne!(*other_class, first);
    assert_ne!(*other_class, *b);
    let mapped = ctx.pooled_buffer(
        "gcls.test.pool",
        1000,
        wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
    );
    assert!(
        *mapped != first && *mapped != *b,
        "another usage, another buffer"
    );
    let desc =
        gcls::gpu::fetch_texture_desc("gcls.test.pool_tex", wgpu::TextureFormat::R32Float, 8, 2, 1);
    let t = ctx.pooled_texture(&desc);
    let t2 = ctx.pooled_texture(&desc);
    assert_ne!(*t, *t2);
    let first_tex = (*t).clone();
    drop(t);
    assert_eq!(*ctx.pooled_texture(&desc), first_tex);
}

/// Runs `work(k)` for every k in `0..n` on its own thread, all starting together; returns the
/// results in order.
fn at_once<T: Send>(n: usize, work: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let start = Barrier::new(n);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..n)
            .map(|k| {
                let (start, work) = (&start, &work);
                s.spawn(move || {
                    start.wait();
                    work(k)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

/// A decode output as bytes (floats by their bits, NaN payloads included).
fn decode_bytes(out: &DecodeOutput) -> Vec<u8> {
    let mut b = out.mask.clone();
    b.extend(out.modulation_lsb.iter().flat_map(|v| v.to_le_bytes()));
    for a in &out.axes {
        b.extend(a.coord_px.iter().flat_map(|v| v.to_bits().to_le_bytes()));
        b.extend(a.sigma_px.iter().flat_map(|v| v.to_bits().to_le_bytes()));
        b.extend(a.stripe.iter().flat_map(|v| v.to_le_bytes()));
    }
    b
}

/// Stack `k`: two shapes (8-bit 97×41, 12-bit 64×30), two contents of each.
fn stack(k: usize) -> Stack {
    let projector = Projector {
        width: 640,
        height: 480,
    };
    let set = PatternSet::gcls(projector, &[Axis::Columns, Axis::Rows], 8, 2, true).unwrap();
    let bit_depth = if k % 2 == 0 { 8 } else { 12 };
    let mut r = Lcg(k as u64 + 1);
    let scene = AnalyticScene {
        camera: CameraInfo {
            width: if k % 2 == 0 { 97 } else { 64 },
            height: if k % 2 == 0 { 41 } else { 30 },
            bit_depth,
        },
        u: [r.next() * 50.0, 0.5 + r.next() * 3.0, r.next() * 0.5, 0.0],
        v: [r.next() * 50.0, r.next() * 0.5, 0.5 + r.next() * 3.0, 0.0],
        black: 0.05,
        white: 0.8,
        blur_px: 0.7,
        noise_lsb: (1u64 << (bit_depth - 8)) as f64,
        seed: k as u64,
        shadows: vec![[30.0, 10.0, 5.0]],
    };
    generate(&set, &scene).0
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn decodes_on_one_context_from_four_threads_equal_the_serial_ones() {
    let Some(shared) = common::gpu() else { return };
    // A context whose bindings take 8 rows of the 8-bit stack: several bands per decode.
    let mut banded = GpuContext::open_required().unwrap();
    banded.cap_binding_bytes(8 * 97 * 28);
    let stacks: Vec<Stack> = (0..4).map(stack).collect();
    let config = DecodeConfig::default();
    for ctx in [shared, &banded] {
        let serial: Vec<Vec<u8>> = stacks
            .iter()
            .map(|s| decode_bytes(&decode(s, &config, Some(ctx), &mut Timings::default()).unwrap()))
            .collect();
        for round in 0..2 {
            let parallel = at_once(4, |k| {
                let mut t = Timings::default();
                decode_bytes(&decode(&stacks[k], &config, Some(ctx), &mut t).unwrap())
            });
            for k in 0..4 {
                assert!(
                    parallel[k] == serial[k],
                    "round {round}: stack {k} decoded at once with others differs from its serial decode"
                );
            }
        }
    }
    let mut t = Timings::default();
    let bands = decode(&stacks[0], &config, Some(&banded), &mut t).map(|_| t.bands);
    assert!(bands.unwrap() > 1, "the capped context decodes in bands");
}

/// A 96×64 scene under the paper's rig (a plane and a sphere, camera blur), with noise keyed
/// by `seed`; `blur_px` 0 shades in the sensor pass.
fn scene(seed: u64, blur_px: f32) -> gcls::scene::Scene {
    let text = format!(
        r#"
seed = {seed}
supersampling = 1
[rig]
preset = "paper"
[rig.camera]
width = 96
height = 64
focal_px = [222.81, 222.81]
[sensor]
blur_px = {blur_px}
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
albedo = 0.4
[[mesh]]
part = "sphere"
radius_mm = 30.0
subdivisions = 3
translate_mm = [-40.0, 10.0, 0.0]
"#
    );
    gcls::scene::Scene::parse(
        &text,
        std::path::Path::new("test.toml"),
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

/// A render's frames and truth as bytes (floats by their bits).
fn render_bytes(r: &gcls::synth::Rendered) -> Vec<u8> {
    let mut b = Vec::new();
    for f in &r.stack.frames {
        match f {
            Samples::U8(v) => b.extend_from_slice(v),
            Samples::U16(v) => b.extend(v.iter().flat_map(|x| x.to_le_bytes())),
        }
    }
    let t = &r.truth;
    let floats = t
        .xyz
        .iter()
        .flatten()
        .chain(t.normal.iter().flatten())
        .chain(t.projector_uv.iter().flatten());
    b.extend(floats.flat_map(|v| v.to_bits().to_le_bytes()));
    b.extend_from_slice(&t.mask);
    b
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn renders_on_one_context_from_three_threads_equal_the_serial_ones() {
    let Some(ctx) = common::gpu() else { return };
    // Two with camera blur (the same pooled keys), one shading in the sensor pass.
    let scenes: Vec<_> = [(11, 0.8), (12, 0.8), (13, 0.0)]
        .into_iter()
        .map(|(seed, blur)| scene(seed, blur))
        .collect();
    let render = |s: &gcls::scene::Scene| {
        render_bytes(&gcls::synth::render(s, Some(ctx), &mut |_, _| {}).unwrap())
    };
    let serial: Vec<Vec<u8>> = scenes.iter().map(render).collect();
    assert!(serial[0] != serial[1], "the seeds give different frames");
    let parallel = at_once(3, |k| render(&scenes[k]));
    for k in 0..3 {
        assert!(
            parallel[k] == serial[k],
            "scene {k} rendered at once with others differs from its serial render"
        );
    }
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn patterns_and_heights_on_one_context_from_four_threads_equal_the_serial_ones() {
    let Some(ctx) = common::gpu() else { return };
    let projector = Projector {
        width: 333,
        height: 97,
    };
    let set = PatternSet::gcls(projector, &[Axis::Columns], 8, 2, true).unwrap();
    let roles: Vec<FrameRole> = set.frames().into_iter().take(4).collect();
    let pattern = |k: usize| gcls::pattern::gpu::render(ctx, &set, roles[k], 230, 20).unwrap();
    let serial: Vec<Vec<u8>> = (0..4).map(pattern).collect();
    for round in 0..2 {
        let parallel = at_once(4, pattern);
        assert!(
            parallel == serial,
            "round {round}: patterns rendered at once differ"
        );
    }

    // Heights of four random code and calibration maps of one size (same pooled keys).
    let (w, h) = (70usize, 23usize);
    type HeightInputs = (Vec<f32>, Vec<[f32; 4]>, Vec<[f32; 4]>);
    let inputs: Vec<HeightInputs> = (0..4)
        .map(|k| {
            let mut r = Lcg(100 + k as u64);
            let code = (0..w * h).map(|_| r.next() as f32 * 600.0).collect();
            let calib = (0..w * h)
                .map(|_| {
                    let d = 100.0 + r.next() as f32 * 50.0;
                    [d, 300.0 + r.next() as f32, r.next() as f32 * 600.0, 1.0]
                })
                .collect();
            let ev = (0..w * h)
                .map(|_| [r.next() as f32, r.next() as f32, 0.01, -0.02])
                .collect();
            (code, calib, ev)
        })
        .collect();
    let height = |k: usize| {
        let (code, calib, ev) = &inputs[k];
        let mut t = gcls::measure::gpu::HeightTimings::default();
        let out =
            gcls::measure::gpu::measure(ctx, w, code, calib, Some(ev.as_slice()), &mut t).unwrap();
        out.iter()
            .flatten()
            .flat_map(|v| v.to_bits().to_le_bytes())
            .collect::<Vec<u8>>()
    };
    let serial: Vec<Vec<u8>> = (0..4).map(height).collect();
    assert!(serial[0] != serial[1]);
    let parallel = at_once(4, height);
    assert!(parallel == serial, "heights measured at once differ");
}
