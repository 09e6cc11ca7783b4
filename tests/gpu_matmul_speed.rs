//! Timing harness for the matmul kernels of linear.wgsl (no assertions on time). The
//! kernel alone is timed: the op recorded R times in one command buffer, no upload or
//! read-back. Kernels are A/B interleaved in one process (round-robin, medians), so that a
//! loaded machine affects each alike.
//!
//! nice -n 2 cargo test --release --test gpu_matmul_speed -- --ignored --nocapture
//!
//! - `matmul_gflops`: every `MatmulKernel` through `linear_op_with`, at 1024^3 and the
//!   score network's shapes.
//! - `matmul_gflops_file`: entry points of a WGSL file read at run time
//!   (`ROBOKEYGEN_SPEED_WGSL=path`, `ROBOKEYGEN_SPEED_ENTRIES=entry:64x64,...` with each
//!   entry's output tile, rows x columns per workgroup), checked against a CPU product
//!   first: tries a kernel variant without rebuilding the crate.
//!
//! `ROBOKEYGEN_SPEED_ROUNDS=N` (default 5), `ROBOKEYGEN_SPEED_SHAPES=MxNxK,...`,
//! `ROBOKEYGEN_SPEED_K4ONLY=1`: check the file's kernels only where K % 4 == 0.

use robokeygen::gpu::kernels::{linear_op_with, Act, LinearArgs, Op, StepTable};
use robokeygen::gpu::{GpuContext, MatmulKernel};
use std::time::Instant;

const SHAPES: &[(usize, usize, usize)] = &[(1024, 1024, 1024), (2560, 512, 512), (640, 512, 51), (2560, 512, 128), (2560, 51, 512)];

fn rounds() -> usize {
    std::env::var("ROBOKEYGEN_SPEED_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(5)
}

fn shapes() -> Vec<(usize, usize, usize)> {
    match std::env::var("ROBOKEYGEN_SPEED_SHAPES") {
        Ok(s) if !s.trim().is_empty() => s
            .split(',')
            .map(|t| {
                let v: Vec<usize> = t.trim().split('x').map(|d| d.parse().expect("ROBOKEYGEN_SPEED_SHAPES: MxNxK,...")).collect();
                assert_eq!(v.len(), 3, "ROBOKEYGEN_SPEED_SHAPES: MxNxK,...");
                (v[0], v[1], v[2])
            })
            .collect(),
        _ => SHAPES.to_vec(),
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn inputs(m: usize, n: usize, k: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let x = (0..m * k).map(|i| ((i * 7919) % 13) as f32 * 0.1 - 0.6).collect();
    let w = (0..n * k).map(|i| ((i * 104729) % 11) as f32 * 0.05 - 0.25).collect();
    let b = (0..n).map(|i| (i % 3) as f32 * 0.5).collect();
    (x, w, b)
}

/// Round-robin timing of `run(i, reps)` for i < count; prints GFLOP/s medians.
fn ab(names: &[String], m: usize, n: usize, k: usize, mut run: impl FnMut(usize, usize) -> f64) {
    let flop = 2.0 * (m * n * k) as f64;
    // repetitions for about 0.3 s at 1 GFLOP/s, at least 1
    let reps = ((0.3e9 / flop) as usize).max(1);
    for i in 0..names.len() {
        run(i, 1); // warm-up: pipeline compile, first touch
    }
    let rounds = rounds();
    let mut times = vec![Vec::new(); names.len()];
    for _ in 0..rounds {
        for (i, t) in times.iter_mut().enumerate() {
            t.push(run(i, reps) / reps as f64);
        }
    }
    let line: Vec<String> = names.iter().zip(times.iter_mut()).map(|(nm, t)| format!("{nm} {:.2}", flop / median(t) / 1e9)).collect();
    eprintln!("{m}x{n}x{k} (x{reps}, {rounds} rounds) GFLOP/s: {}", line.join(", "));
}

/// Seconds for `reps` dispatches of `op` in one command buffer.
fn time_op(ctx: &GpuContext, op: &Op, steps: &StepTable, reps: usize) -> f64 {
    let t = Instant::now();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        for _ in 0..reps {
            op.record(&mut pass, steps, 0);
        }
    }
    ctx.submit_wait(enc, "matmul speed").unwrap();
    t.elapsed().as_secs_f64()
}

#[test]
#[ignore]
fn matmul_gflops() {
    let Some(ctx) = robokeygen::gpu::context_or_skip("gpu_matmul_speed").unwrap() else { return };
    eprintln!("device: {}", ctx.describe());
    let names: Vec<String> = MatmulKernel::ALL.iter().map(|k| format!("{k:?}")).collect();
    for (m, n, k) in shapes() {
        let (x, w, b) = inputs(m, n, k);
        let (x, w, b) = (ctx.upload(&x, "x").unwrap(), ctx.upload(&w, "w").unwrap(), ctx.upload(&b, "b").unwrap());
        let y = ctx.storage(m * n, "y").unwrap();
        let steps = StepTable::new(&ctx, 1);
        let ops: Vec<Op> = MatmulKernel::ALL
            .iter()
            .map(|&kn| linear_op_with(&ctx, kn, "speed", &LinearArgs { x: &x, w: &w, bias: Some(&b), add1: None, add2: None, y: &y, m, n, k, act: Act::Silu }).unwrap())
            .collect();
        ab(&names, m, n, k, |i, reps| time_op(&ctx, &ops[i], &steps, reps));
    }
}

// ------------------------------------------------------------ kernels from a file

/// linear.wgsl's `LinearParams`.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    m: u32,
    n: u32,
    k: u32,
    flags: u32,
    a1_div: u32,
    a1_step: u32,
    a2_div: u32,
    a2_step: u32,
}

struct FileKernels {
    group0: wgpu::BindGroupLayout,
    step_bind: wgpu::BindGroup,
    dummy: wgpu::Buffer,
    /// (entry, tile rows, tile columns, pipeline)
    entries: Vec<(String, usize, usize, wgpu::ComputePipeline)>,
}

fn layout_entry(binding: u32, ty: wgpu::BufferBindingType, dynamic: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry { binding, visibility: wgpu::ShaderStages::COMPUTE, ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: dynamic, min_binding_size: None }, count: None }
}

fn file_kernels(ctx: &GpuContext, path: &str, spec: &str) -> FileKernels {
    let dev = &ctx.device;
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let src = robokeygen::gpu::shaders::expand_text("linear.wgsl", &text).unwrap();
    let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(path), source: wgpu::ShaderSource::Wgsl(src.into()) });
    let ro = wgpu::BufferBindingType::Storage { read_only: true };
    let mut e0: Vec<_> = (0..5).map(|i| layout_entry(i, ro, false)).collect();
    e0.push(layout_entry(5, wgpu::BufferBindingType::Storage { read_only: false }, false));
    e0.push(layout_entry(6, wgpu::BufferBindingType::Uniform, false));
    let group0 = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: None, entries: &e0 });
    let group1 = dev.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: None, entries: &[layout_entry(0, wgpu::BufferBindingType::Uniform, true)] });
    let pl = dev.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: None, bind_group_layouts: &[Some(&group0), Some(&group1)], immediate_size: 0 });
    let step_buf = ctx.uniform(&[0u32; 64], "steps");
    let step_bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
        label: None,
        layout: &group1,
        entries: &[wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: &step_buf, offset: 0, size: wgpu::BufferSize::new(256) }) }],
    });
    let entries = spec
        .split(',')
        .map(|s| {
            let (name, tile) = s.trim().split_once(':').expect("ROBOKEYGEN_SPEED_ENTRIES: entry:RxC,...");
            let (r, c) = tile.split_once('x').expect("ROBOKEYGEN_SPEED_ENTRIES: entry:RxC,...");
            let p = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(name),
                compilation_options: wgpu::PipelineCompilationOptions { constants: &[("ACT", 1.0)], zero_initialize_workgroup_memory: false },
                cache: None,
            });
            (name.to_string(), r.parse().unwrap(), c.parse().unwrap(), p)
        })
        .collect();
    ctx.check("compiling the file's kernels").unwrap();
    let dummy = ctx.storage(4, "dummy").unwrap();
    FileKernels { group0, step_bind, dummy, entries }
}

struct Bound {
    groups: Vec<wgpu::BindGroup>,
    y: wgpu::Buffer,
}

#[allow(clippy::too_many_arguments)]
fn bind(ctx: &GpuContext, fk: &FileKernels, x: &[f32], w: &[f32], b: &[f32], m: usize, n: usize, k: usize) -> Bound {
    let (xb, wb, bb) = (ctx.upload(x, "x").unwrap(), ctx.upload(w, "w").unwrap(), ctx.upload(b, "b").unwrap());
    let y = ctx.storage(m * n, "y").unwrap();
    let p = ctx.uniform(&Params { m: m as u32, n: n as u32, k: k as u32, flags: 1, a1_div: 1, a1_step: 0, a2_div: 1, a2_step: 0 }, "params");
    let bufs = [&xb, &wb, &bb, &fk.dummy, &fk.dummy, &y, &p];
    let entries: Vec<_> = bufs.iter().enumerate().map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() }).collect();
    let g = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &fk.group0, entries: &entries });
    Bound { groups: vec![g], y }
}

#[allow(clippy::too_many_arguments)]
fn run_file(ctx: &GpuContext, fk: &FileKernels, bd: &Bound, i: usize, m: usize, n: usize, reps: usize, read: bool) -> (f64, Vec<f32>) {
    let (_, tr, tc, p) = &fk.entries[i];
    let rb = robokeygen::gpu::device::Readback::new(ctx, if read { m * n } else { 0 }, "y");
    let t = Instant::now();
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(p);
        pass.set_bind_group(0, &bd.groups[0], &[]);
        pass.set_bind_group(1, &fk.step_bind, &[0]);
        for _ in 0..reps {
            pass.dispatch_workgroups(n.div_ceil(*tc) as u32, m.div_ceil(*tr) as u32, 1);
        }
    }
    rb.record(&mut enc, &bd.y);
    ctx.submit_wait(enc, "file kernel").unwrap();
    let s = t.elapsed().as_secs_f64();
    (s, if read { rb.read(ctx).unwrap() } else { Vec::new() })
}

fn silu_linear_ref(x: &[f32], w: &[f32], b: &[f32], k: usize, r: usize, c: usize) -> f32 {
    let v = (0..k).map(|i| x[r * k + i] as f64 * w[c * k + i] as f64).sum::<f64>() + b[c] as f64;
    (v / (1.0 + (-v).exp())) as f32
}

fn check_file(ctx: &GpuContext, fk: &FileKernels, i: usize, m: usize, n: usize, k: usize) {
    let (x, w, b) = inputs(m, n, k);
    let bd = bind(ctx, fk, &x, &w, &b, m, n, k);
    let (_, got) = run_file(ctx, fk, &bd, i, m, n, 1, true);
    // every output of small products, a strided sample of large ones
    let step = ((m * n) / 20000).max(1);
    for idx in (0..m * n).step_by(step).chain([m * n - 1]) {
        let (r, c) = (idx / n, idx % n);
        let want = silu_linear_ref(&x, &w, &b, k, r, c);
        let e = (got[idx] - want).abs() / (1.0 + want.abs());
        assert!(e < 1e-4, "{} {m}x{n}x{k}: y[{r}, {c}] = {} vs {want}", fk.entries[i].0, got[idx]);
    }
}

#[test]
#[ignore]
fn matmul_gflops_file() {
    let (Ok(path), Ok(spec)) = (std::env::var("ROBOKEYGEN_SPEED_WGSL"), std::env::var("ROBOKEYGEN_SPEED_ENTRIES")) else {
        eprintln!("set ROBOKEYGEN_SPEED_WGSL and ROBOKEYGEN_SPEED_ENTRIES");
        return;
    };
    let Some(ctx) = robokeygen::gpu::context_or_skip("gpu_matmul_speed").unwrap() else { return };
    eprintln!("device: {}", ctx.describe());
    let fk = file_kernels(&ctx, &path, &spec);
    // kernels that need K % 4 == 0 are checked only there
    let k4_only = std::env::var("ROBOKEYGEN_SPEED_K4ONLY").is_ok_and(|v| v == "1");
    for i in 0..fk.entries.len() {
        // llvmpipe compiles on first dispatch: this one's time is the compile time
        let t = Instant::now();
        check_file(&ctx, &fk, i, 1, 1, 4);
        eprintln!("{}: first dispatch (compile) {:.1} s", fk.entries[i].0, t.elapsed().as_secs_f64());
        for &(m, n, k) in &[(1, 1, 1), (7, 13, 5), (65, 70, 17), (130, 51, 99), (33, 129, 64), (200, 3, 300), (67, 515, 131), (5, 7, 4), (67, 515, 132)] {
            if k % 4 != 0 && k4_only {
                continue;
            }
            check_file(&ctx, &fk, i, m, n, k);
        }
    }
    let names: Vec<String> = fk.entries.iter().map(|e| e.0.clone()).collect();
    for (m, n, k) in shapes() {
        let (x, w, b) = inputs(m, n, k);
        let bd = bind(&ctx, &fk, &x, &w, &b, m, n, k);
        ab(&names, m, n, k, |i, reps| run_file(&ctx, &fk, &bd, i, m, n, reps, false).0);
        for i in 0..fk.entries.len() {
            check_file(&ctx, &fk, i, m, n, k);
        }
    }
}
