// TEMPORARY perf probe (to be deleted).
use robokeygen::gpu::kernels::{linear_op, Act, LinearArgs, StepTable};
use std::time::Instant;

const NAIVE: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(16, 16)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    let c = g.x; let r = g.y;
    if (r >= p.m || c >= p.n) { return; }
    var s = 0.0;
    for (var k = 0u; k < p.k; k = k + 1u) { s = s + x[r * p.k + k] * w[c * p.k + k]; }
    y[r * p.n + c] = s;
}
"#;

// register-blocked, no shared memory: each invocation 4 rows x 4 cols, vec4 along k
const REG: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    let c0 = g.x * 4u; let r0 = g.y * 4u;
    let k4 = p.k / 4u;
    var acc: array<vec4<f32>, 4>;
    for (var kk = 0u; kk < k4; kk = kk + 1u) {
        let w0 = w[(c0 + 0u) * k4 + kk]; let w1 = w[(c0 + 1u) * k4 + kk];
        let w2 = w[(c0 + 2u) * k4 + kk]; let w3 = w[(c0 + 3u) * k4 + kk];
        for (var i = 0u; i < 4u; i = i + 1u) {
            let a = x[(r0 + i) * k4 + kk];
            acc[i] = acc[i] + vec4<f32>(dot(a, w0), dot(a, w1), dot(a, w2), dot(a, w3));
        }
    }
    for (var i = 0u; i < 4u; i = i + 1u) {
        for (var j = 0u; j < 4u; j = j + 1u) { y[(r0 + i) * p.n + c0 + j] = acc[i][j]; }
    }
}
"#;

// rows uniform per workgroup: 8 rows x (64 lanes x 4 columns)
const ROWS: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(64)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let r0 = wid.y * 8u;
    let c0 = wid.x * 256u + lid.x;
    var acc: array<vec4<f32>, 8>;
    let kd = p.k;
    var cw: array<u32, 4>;
    for (var j = 0u; j < 4u; j = j + 1u) { cw[j] = min(c0 + 64u * j, p.n - 1u) * kd; }
    for (var k = 0u; k < kd; k = k + 1u) {
        let wv = vec4<f32>(w[cw[0] + k], w[cw[1] + k], w[cw[2] + k], w[cw[3] + k]);
        for (var i = 0u; i < 8u; i = i + 1u) {
            let xv = x[min(r0 + i, p.m - 1u) * kd + k];
            acc[i] = acc[i] + xv * wv;
        }
    }
    for (var i = 0u; i < 8u; i = i + 1u) {
        let r = r0 + i;
        if (r >= p.m) { break; }
        for (var j = 0u; j < 4u; j = j + 1u) {
            let c = c0 + 64u * j;
            if (c < p.n) { y[r * p.n + c] = acc[i][j]; }
        }
    }
}
"#;

const ALU: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) g: vec3<u32>) {
    var a = vec4<f32>(f32(g.x) * 1e-9, 1.0, 2.0, 3.0);
    var b = vec4<f32>(0.999);
    var c = vec4<f32>(1e-3);
    var d = vec4<f32>(0.5);
    for (var k = 0u; k < p.k; k = k + 1u) {
        a = a * b + c; d = d * b + c;
        c = c * b + a; b = b * 0.99999 + 1e-6;
    }
    y[g.x] = a.x + d.y + c.z + x[0] + w[0];
}
"#;

const UNI: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) g: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    var s = 0.0;
    let base = wid.x * 64u;
    for (var k = 0u; k < p.k; k = k + 1u) { s = s + x[base + k] * w[k]; }
    y[g.x] = s;
}
"#;
const DIV: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) g: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    var s = 0.0;
    let base = g.x;
    for (var k = 0u; k < p.k; k = k + 1u) { s = s + x[base + k] * w[k]; }
    y[g.x] = s;
}
"#;

const DIV4: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> w: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) g: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    let base = g.x;
    for (var k = 0u; k < p.k; k = k + 1u) { s = s + x[base + k] * w[k]; }
    y[g.x] = s.x + s.y + s.z + s.w;
}
"#;

// 8 rows x 8 cols per lane, workgroup 64 lanes as 8 x 8 -> 64 x 64 tile
const BIG: &str = r#"
struct P { m: u32, n: u32, k: u32, pad: u32 }
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<uniform> p: P;
@compute @workgroup_size(8, 8)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let r0 = wid.y * 64u + lid.y;
    let c0 = wid.x * 64u + lid.x;
    let kd = p.k;
    var a0: vec4<f32>; var a1: vec4<f32>; var a2: vec4<f32>; var a3: vec4<f32>;
    var a4: vec4<f32>; var a5: vec4<f32>; var a6: vec4<f32>; var a7: vec4<f32>;
    var b0: vec4<f32>; var b1: vec4<f32>; var b2: vec4<f32>; var b3: vec4<f32>;
    var b4: vec4<f32>; var b5: vec4<f32>; var b6: vec4<f32>; var b7: vec4<f32>;
    for (var k = 0u; k < kd; k = k + 1u) {
        let wl = vec4<f32>(w[(c0) * kd + k], w[(c0 + 8u) * kd + k], w[(c0 + 16u) * kd + k], w[(c0 + 24u) * kd + k]);
        let wh = vec4<f32>(w[(c0 + 32u) * kd + k], w[(c0 + 40u) * kd + k], w[(c0 + 48u) * kd + k], w[(c0 + 56u) * kd + k]);
        var xv = x[(r0) * kd + k]; a0 = a0 + xv * wl; b0 = b0 + xv * wh;
        xv = x[(r0 + 8u) * kd + k]; a1 = a1 + xv * wl; b1 = b1 + xv * wh;
        xv = x[(r0 + 16u) * kd + k]; a2 = a2 + xv * wl; b2 = b2 + xv * wh;
        xv = x[(r0 + 24u) * kd + k]; a3 = a3 + xv * wl; b3 = b3 + xv * wh;
        xv = x[(r0 + 32u) * kd + k]; a4 = a4 + xv * wl; b4 = b4 + xv * wh;
        xv = x[(r0 + 40u) * kd + k]; a5 = a5 + xv * wl; b5 = b5 + xv * wh;
        xv = x[(r0 + 48u) * kd + k]; a6 = a6 + xv * wl; b6 = b6 + xv * wh;
        xv = x[(r0 + 56u) * kd + k]; a7 = a7 + xv * wl; b7 = b7 + xv * wh;
    }
    y[r0 * p.n + c0] = a0.x + b0.x + a1.y + a2.z + a3.w + a4.x + a5.y + a6.z + a7.w + b1.x + b2.y + b3.z + b4.w + b5.x + b6.y + b7.z;
}
"#;

fn raw_pipeline(ctx: &robokeygen::gpu::GpuContext, src: &str) -> wgpu::ComputePipeline {
    let d = wgpu::ShaderModuleDescriptor { label: None, source: wgpu::ShaderSource::Wgsl(src.into()) };
    let m = match std::env::var("PROBE_CHECKS").as_deref() {
        Ok("none") => unsafe { ctx.device.create_shader_module_trusted(d, wgpu::ShaderRuntimeChecks::unchecked()) },
        Ok("bounds") => unsafe { ctx.device.create_shader_module_trusted(d, wgpu::ShaderRuntimeChecks { force_loop_bounding: false, ..wgpu::ShaderRuntimeChecks::checked() }) },
        _ => ctx.device.create_shader_module(d),
    };
    ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor { label: None, layout: None, module: &m, entry_point: Some("main"), compilation_options: Default::default(), cache: None })
}

#[test]
fn probe() {
    let ctx = robokeygen::gpu::GpuContext::new().unwrap();
    let sz: usize = std::env::var("PROBE_N").ok().and_then(|v| v.parse().ok()).unwrap_or(512);
    let (m, n, k) = (sz, sz, sz);
    let x = ctx.upload(&vec![0.5f32; m * k], "x").unwrap();
    let w = ctx.upload(&vec![0.25f32; n * k], "w").unwrap();
    let y = ctx.storage(m * n, "y").unwrap();
    let pb = ctx.uniform(&[m as u32, n as u32, k as u32, 0u32], "p");
    let steps = StepTable::new(&ctx, 1);
    let mine = linear_op(&ctx, "mine", &LinearArgs { x: &x, w: &w, bias: None, add1: None, add2: None, y: &y, m, n, k, act: Act::None }).unwrap();
    {
        let a = candle_core::Tensor::ones((m, k), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap();
        let b = candle_core::Tensor::ones((k, n), candle_core::DType::F32, &candle_core::Device::Cpu).unwrap();
        for _ in 0..3 {
            let t = Instant::now();
            for _ in 0..20 { let _c = a.matmul(&b).unwrap(); }
            let s = t.elapsed().as_secs_f64();
            eprintln!("candle cpu {sz}^3 x20: {:.3} s, {:.2} GFLOP/s", s, 40.0 * (m * n * k) as f64 / s / 1e9);
        }
    }
    let which = std::env::var("PROBE").unwrap_or("mine,naive,reg".into());
    for name in which.split(',') {
        let run = |enc: &mut wgpu::CommandEncoder| {
            let mut pass = enc.begin_compute_pass(&Default::default());
            match name {
                "mine" => mine.record(&mut pass, &steps, 0),
                _ => {
                    let pl = raw_pipeline(&ctx, match name { "big" => BIG, "div4" => DIV4, "uni" => UNI, "div" => DIV, "alu" => ALU, "naive" => NAIVE, "rows" => ROWS, _ => REG });
                    let bg = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &pl.get_bind_group_layout(0), entries: &[
                        wgpu::BindGroupEntry { binding: 0, resource: x.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: w.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: y.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 3, resource: pb.as_entire_binding() }] });
                    pass.set_pipeline(&pl);
                    pass.set_bind_group(0, &bg, &[]);
                    if name == "big" { pass.dispatch_workgroups((n as u32) / 64, (m as u32) / 64, 1) } else if name == "uni" || name == "div" || name == "div4" { pass.dispatch_workgroups((m * n / 64) as u32 / 64, 1, 1) } else if name == "alu" { pass.dispatch_workgroups((m * n / 64) as u32 / 64, 1, 1) } else if name == "rows" { pass.dispatch_workgroups((n as u32).div_ceil(256), (m as u32).div_ceil(8), 1) } else if name == "naive" { pass.dispatch_workgroups((n as u32).div_ceil(16), (m as u32).div_ceil(16), 1) } else { pass.dispatch_workgroups((n as u32) / 32, (m as u32) / 32, 1) }
                }
            }
        };
        for rep in 0..2 {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            run(&mut enc);
            let t = Instant::now();
            ctx.submit_wait(enc, "probe").unwrap();
            let s = t.elapsed().as_secs_f64();
            eprintln!("{name} {sz}^3 rep {rep}: {:.3} s, {:.2} GFLOP/s", s, 2.0 * (m * n * k) as f64 / s / 1e9);
        }
    }
}
