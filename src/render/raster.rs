//! The GPU side of the renderer: buffers, the pipelines of `shaders/render.wgsl` (MSAA
//! colour and single-sample mask and depth as two passes, or all three in one pass),
//! render targets sized per image, and read-back into CPU images.

use super::geometry::{shape_mesh, unit_box, unit_cylinder, unit_sphere, TriMesh, Vertex};
use crate::camera::Intrinsics;
use crate::gpu::{shaders, GpuContext};
use anyhow::{anyhow, bail, Result};
use std::sync::{Arc, Mutex};

/// Samples per pixel of the colour pass.
pub const MSAA: u32 = 4;
/// Props (distractor shapes) one frame may hold.
pub const MAX_PROPS: usize = 16;
/// Lights one frame may hold (the shader's arrays).
pub const MAX_LIGHTS: usize = 4;
/// Near and far planes, metres: geometry outside is clipped.
pub const NEAR: f64 = 0.01;
pub const FAR: f64 = 100.0;

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R16Uint;
const ZCAM_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// `Camera` of render.wgsl.
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CameraUniform {
    pub proj: [f32; 4],
    pub range: [f32; 4],
    pub ambient: [f32; 4],
    pub light_dir: [[f32; 4]; MAX_LIGHTS],
    pub light_col: [[f32; 4]; MAX_LIGHTS],
    pub counts: [u32; 4],
}

/// `Slot` of render.wgsl (176 bytes).
#[repr(C)]
#[derive(Debug, Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SlotData {
    pub model: [[f32; 4]; 4],
    pub normal: [[f32; 4]; 4],
    pub tint: [f32; 4],
    pub shade: [f32; 4],
    pub id: [u32; 4],
}

/// The clip coefficients of render.wgsl's `proj`: pixel (u, v) = (fx x/z + cx, fy y/z + cy)
/// with pixel i's centre at i, so framebuffer coordinate = u + 0.5.
pub fn proj_coeffs(k: &Intrinsics) -> [f64; 4] {
    let (w, h) = (k.width as f64, k.height as f64);
    [2.0 * k.fx / w, 2.0 * (k.cx + 0.5) / w - 1.0, -2.0 * k.fy / h, 1.0 - 2.0 * (k.cy + 0.5) / h]
}

/// Which shape a prop is drawn from (unit shapes in the shared vertex buffer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnitShape {
    Box,
    Cylinder,
    Sphere,
}

/// A draw: an index range and the instance (slot) it runs as; instance 0 = the robot.
pub struct Draw {
    pub shape: UnitShape,
    pub slot: u32,
}

struct Targets {
    w: u32,
    h: u32,
    msaa_color: wgpu::TextureView,
    msaa_depth: wgpu::TextureView,
    resolve: wgpu::Texture,
    resolve_view: wgpu::TextureView,
    id: wgpu::Texture,
    id_view: wgpu::TextureView,
    zcam: wgpu::Texture,
    zcam_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
    rgba_out: wgpu::Buffer,
    id_out: wgpu::Buffer,
    zcam_out: wgpu::Buffer,
}

/// Raw images read back: RGBA (premultiplied by coverage), mask ids, camera z.
pub struct RawImages {
    pub rgba: Vec<u8>,
    pub id: Vec<u16>,
    pub zcam: Vec<f32>,
}

/// Device buffers and pipelines for one robot.
pub struct Raster {
    pub ctx: Arc<GpuContext>,
    _layout: wgpu::BindGroupLayout,
    // Each pipeline twice: [all faces, back faces culled].
    rgb: [wgpu::RenderPipeline; 2],
    /// Colour, mask id and depth in one single-sample pass (the fast path, without MSAA).
    all1: [wgpu::RenderPipeline; 2],
    label: [wgpu::RenderPipeline; 2],
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    robot_indices: u32,
    shapes: [(UnitShape, std::ops::Range<u32>); 3],
    camera: wgpu::Buffer,
    slots: wgpu::Buffer,
    pub n_slots: usize,
    bind: wgpu::BindGroup,
    targets: Mutex<Option<Targets>>,
}

fn row_bytes(w: u32, bpp: u32) -> u32 {
    (w * bpp).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

impl Raster {
    /// Uploads `robot` (slots 0..n_links) and the unit prop shapes; `n_links` slots for the
    /// robot, then MAX_PROPS for props.
    pub fn new(ctx: Arc<GpuContext>, robot: &TriMesh, n_links: usize) -> Result<Raster> {
        let device = &ctx.device;
        let mut all = robot.clone();
        let robot_indices = all.indices.len() as u32;
        let mut shapes = Vec::new();
        for (kind, shape) in [(UnitShape::Box, unit_box()), (UnitShape::Cylinder, unit_cylinder(32)), (UnitShape::Sphere, unit_sphere(16, 32))] {
            let start = all.indices.len() as u32;
            all.append(&shape_mesh(&shape, &glam::DAffine3::IDENTITY, [1.0; 3], 0));
            shapes.push((kind, start..all.indices.len() as u32));
        }
        let shapes: [(UnitShape, std::ops::Range<u32>); 3] = shapes.try_into().map_err(|_| anyhow!("three unit shapes"))?;
        let vbytes: &[u8] = bytemuck::cast_slice(&all.vertices);
        let ibytes: &[u8] = bytemuck::cast_slice(&all.indices);
        for (what, n) in [("vertex", vbytes.len()), ("index", ibytes.len())] {
            if n as u64 > ctx.limits.max_buffer_size {
                bail!("robot mesh: {what} buffer of {n} bytes exceeds the device's {} byte limit on {}", ctx.limits.max_buffer_size, ctx.info.name);
            }
        }
        let mk = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            let b = device.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size: (bytes.len() as u64).max(16).div_ceil(4) * 4, usage: usage | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
            ctx.queue.write_buffer(&b, 0, bytes);
            b
        };
        let vertices = mk("render vertices", vbytes, wgpu::BufferUsages::VERTEX);
        let indices = mk("render indices", ibytes, wgpu::BufferUsages::INDEX);
        let n_slots = n_links + MAX_PROPS;
        // the colour pass packs the slot index into 8 bits
        if n_slots > 256 {
            bail!("robot mesh: {n_links} links; the renderer handles at most {}", 256 - MAX_PROPS);
        }
        let camera = device.create_buffer(&wgpu::BufferDescriptor { label: Some("render camera"), size: std::mem::size_of::<CameraUniform>() as u64, usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let slots = device.create_buffer(&wgpu::BufferDescriptor { label: Some("render slots"), size: (n_slots * std::mem::size_of::<SlotData>()) as u64, usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });

        let vf = wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT;
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("render"),
            entries: &[
                wgpu::BindGroupLayoutEntry { binding: 0, visibility: vf, ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Uniform, has_dynamic_offset: false, min_binding_size: None }, count: None },
                wgpu::BindGroupLayoutEntry { binding: 1, visibility: vf, ty: wgpu::BindingType::Buffer { ty: wgpu::BufferBindingType::Storage { read_only: true }, has_dynamic_offset: false, min_binding_size: None }, count: None },
            ],
        });
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("render"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry { binding: 0, resource: camera.as_entire_binding() }, wgpu::BindGroupEntry { binding: 1, resource: slots.as_entire_binding() }],
        });
        let src = shaders::source("render.wgsl")?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some("render.wgsl"), source: wgpu::ShaderSource::Wgsl(src.into()) });
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!("shaders/render.wgsl: does not compile on {}: {e}", ctx.info.name);
        }
        let playout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some("render"), bind_group_layouts: &[Some(&layout)], immediate_size: 0 });
        let attrs = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Uint32];
        let vlayout = wgpu::VertexBufferLayout { array_stride: std::mem::size_of::<Vertex>() as u64, step_mode: wgpu::VertexStepMode::Vertex, attributes: &attrs };
        let make1 = |vs: &str, entry: &str, samples: u32, targets: &[Option<wgpu::ColorTargetState>], cull: bool| -> Result<wgpu::RenderPipeline> {
            let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
            let p = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(entry),
                layout: Some(&playout),
                vertex: wgpu::VertexState { module: &module, entry_point: Some(vs), compilation_options: Default::default(), buffers: &[Some(vlayout.clone())] },
                // Front faces wind counter-clockwise on screen (the convention of COLLADA, STL
                // and OBJ, and of the unit shapes), given the y flip of clip_of.
                primitive: wgpu::PrimitiveState { topology: wgpu::PrimitiveTopology::TriangleList, front_face: wgpu::FrontFace::Ccw, cull_mode: cull.then_some(wgpu::Face::Back), ..Default::default() },
                depth_stencil: Some(wgpu::DepthStencilState { format: DEPTH_FORMAT, depth_write_enabled: Some(true), depth_compare: Some(wgpu::CompareFunction::Less), stencil: Default::default(), bias: Default::default() }),
                multisample: wgpu::MultisampleState { count: samples, mask: !0, alpha_to_coverage_enabled: false },
                fragment: Some(wgpu::FragmentState { module: &module, entry_point: Some(entry), compilation_options: Default::default(), targets }),
                multiview_mask: None,
                cache: None,
            });
            if let Some(e) = pollster::block_on(scope.pop()) {
                bail!("shaders/render.wgsl: entry point {entry:?}: cannot make the pipeline on {}: {e}", ctx.info.name);
            }
            Ok(p)
        };
        let make = |vs: &str, entry: &str, samples: u32, targets: &[Option<wgpu::ColorTargetState>]| -> Result<[wgpu::RenderPipeline; 2]> {
            Ok([make1(vs, entry, samples, targets, false)?, make1(vs, entry, samples, targets, true)?])
        };
        let target = |format| Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL });
        let rgb = make("vs_main", "fs_rgb", MSAA, &[target(COLOR_FORMAT)])?;
        let all1 = make("vs_all", "fs_all", 1, &[target(COLOR_FORMAT), target(ID_FORMAT), target(ZCAM_FORMAT)])?;
        let label = make("vs_label", "fs_label", 1, &[target(ID_FORMAT), target(ZCAM_FORMAT)])?;
        ctx.check("making the renderer's buffers and pipelines")?;
        Ok(Raster { ctx, _layout: layout, rgb, all1, label, vertices, indices, robot_indices, shapes, camera, slots, n_slots, bind, targets: Mutex::new(None) })
    }

    fn make_targets(&self, w: u32, h: u32) -> Result<Targets> {
        let d = &self.ctx.device;
        let max = self.ctx.limits.max_texture_dimension_2d;
        if w > max || h > max {
            bail!("image {w}x{h}: larger than the device's {max} px texture limit on {}", self.ctx.info.name);
        }
        let tex = |label: &str, format, samples, usage| {
            d.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let ra = wgpu::TextureUsages::RENDER_ATTACHMENT;
        let rc = ra | wgpu::TextureUsages::COPY_SRC;
        let view = |t: &wgpu::Texture| t.create_view(&Default::default());
        let out = |label: &str, bpp: u32| d.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size: (row_bytes(w, bpp) * h) as u64, usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST, mapped_at_creation: false });
        let resolve = tex("render resolve", COLOR_FORMAT, 1, rc);
        let id = tex("render id", ID_FORMAT, 1, rc);
        let zcam = tex("render zcam", ZCAM_FORMAT, 1, rc);
        Ok(Targets {
            w,
            h,
            msaa_color: view(&tex("render msaa colour", COLOR_FORMAT, MSAA, ra)),
            msaa_depth: view(&tex("render msaa depth", DEPTH_FORMAT, MSAA, ra)),
            resolve_view: view(&resolve),
            resolve,
            id_view: view(&id),
            id,
            zcam_view: view(&zcam),
            zcam,
            depth_view: view(&tex("render depth", DEPTH_FORMAT, 1, ra)),
            rgba_out: out("render rgba out", 4),
            id_out: out("render id out", 2),
            zcam_out: out("render zcam out", 4),
        })
    }

    /// Draws the robot (slot data for every slot) and `props`, and reads the images back.
    /// With `msaa` false the colour pass takes one sample per pixel (hard edges, faster);
    /// with `cull` back faces are skipped (for consistently wound meshes).
    pub fn render(&self, w: u32, h: u32, camera: &CameraUniform, slots: &[SlotData], props: &[Draw], msaa: bool, cull: bool) -> Result<RawImages> {
        let c = cull as usize;
        if slots.len() != self.n_slots {
            bail!("render: {} slots given, the renderer has {}", slots.len(), self.n_slots);
        }
        if props.len() > MAX_PROPS {
            bail!("render: {} props; at most {MAX_PROPS} per frame", props.len());
        }
        let ctx = &self.ctx;
        let mut guard = self.targets.lock().unwrap_or_else(|e| e.into_inner());
        if guard.as_ref().is_none_or(|t| t.w != w || t.h != h) {
            *guard = Some(self.make_targets(w, h)?);
        }
        let t = guard.as_ref().expect("made above");
        ctx.queue.write_buffer(&self.camera, 0, bytemuck::bytes_of(camera));
        ctx.queue.write_buffer(&self.slots, 0, bytemuck::cast_slice(slots));
        let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("render") });
        let clear0 = wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT), store: wgpu::StoreOp::Store };
        let id_targets = [
            Some(wgpu::RenderPassColorAttachment { view: &t.id_view, depth_slice: None, resolve_target: None, ops: clear0 }),
            Some(wgpu::RenderPassColorAttachment { view: &t.zcam_view, depth_slice: None, resolve_target: None, ops: clear0 }),
        ];
        let depth_of = |view| Some(wgpu::RenderPassDepthStencilAttachment { view, depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }), stencil_ops: None });
        if msaa {
            // MSAA colour, resolved; then the integer mask and the depth at one sample per
            // pixel (integer targets cannot be resolved).
            {
                let colour = wgpu::RenderPassColorAttachment { view: &t.msaa_color, depth_slice: None, resolve_target: Some(&t.resolve_view), ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT), store: wgpu::StoreOp::Discard } };
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor { label: Some("render colour"), color_attachments: &[Some(colour)], depth_stencil_attachment: depth_of(&t.msaa_depth), timestamp_writes: None, occlusion_query_set: None, multiview_mask: None });
                pass.set_pipeline(&self.rgb[c]);
                self.draw_all(&mut pass, props);
            }
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor { label: Some("render labels"), color_attachments: &id_targets, depth_stencil_attachment: depth_of(&t.depth_view), timestamp_writes: None, occlusion_query_set: None, multiview_mask: None });
            pass.set_pipeline(&self.label[c]);
            self.draw_all(&mut pass, props);
        } else {
            let colour = Some(wgpu::RenderPassColorAttachment { view: &t.resolve_view, depth_slice: None, resolve_target: None, ops: clear0 });
            let [id, zcam] = id_targets;
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor { label: Some("render all"), color_attachments: &[colour, id, zcam], depth_stencil_attachment: depth_of(&t.depth_view), timestamp_writes: None, occlusion_query_set: None, multiview_mask: None });
            pass.set_pipeline(&self.all1[c]);
            self.draw_all(&mut pass, props);
        }
        let extent = wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 };
        for (tex, buf, bpp) in [(&t.resolve, &t.rgba_out, 4), (&t.id, &t.id_out, 2), (&t.zcam, &t.zcam_out, 4)] {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo { texture: tex, mip_level: 0, origin: wgpu::Origin3d::ZERO, aspect: wgpu::TextureAspect::All },
                wgpu::TexelCopyBufferInfo { buffer: buf, layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row_bytes(w, bpp)), rows_per_image: Some(h) } },
                extent,
            );
        }
        ctx.check("recording a render")?;
        ctx.queue.submit([enc.finish()]);
        let rgba = read_rows::<u8>(ctx, &t.rgba_out, w, h, 4)?;
        let id = read_rows::<u16>(ctx, &t.id_out, w, h, 2)?;
        let zcam = read_rows::<f32>(ctx, &t.zcam_out, w, h, 4)?;
        ctx.check("rendering")?;
        Ok(RawImages { rgba, id, zcam })
    }

    fn draw_all(&self, pass: &mut wgpu::RenderPass<'_>, props: &[Draw]) {
        pass.set_bind_group(0, &self.bind, &[]);
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        pass.draw_indexed(0..self.robot_indices, 0, 0..1);
        for p in props {
            let range = self.shapes.iter().find(|s| s.0 == p.shape).map(|s| s.1.clone()).unwrap_or(0..0);
            pass.draw_indexed(range, 0, p.slot..p.slot + 1);
        }
    }
}

/// Maps `buf` and copies its `h` rows of `w * bpp` bytes (rows padded to 256 bytes).
fn read_rows<T: bytemuck::Pod>(ctx: &GpuContext, buf: &wgpu::Buffer, w: u32, h: u32, bpp: u32) -> Result<Vec<T>> {
    let slice = buf.slice(..);
    let done = Arc::new(Mutex::new(None));
    let d2 = done.clone();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        *d2.lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
    });
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let result = loop {
        ctx.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| anyhow!("GPU wait failed while reading a render back: {e:?}"))?;
        ctx.check("reading a render back")?;
        if let Some(r) = done.lock().unwrap_or_else(|e| e.into_inner()).take() {
            break r;
        }
        if std::time::Instant::now() > deadline {
            bail!("GPU read-back of a render did not complete within 120 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    };
    result.map_err(|e| anyhow!("GPU read-back of a render failed: {e}"))?;
    let out = {
        let view = slice.get_mapped_range().map_err(|e| anyhow!("GPU read-back: cannot map: {e:?}"))?;
        let stride = row_bytes(w, bpp) as usize;
        let row = (w * bpp) as usize;
        let mut bytes = Vec::with_capacity(row * h as usize);
        for y in 0..h as usize {
            bytes.extend_from_slice(&view[y * stride..y * stride + row]);
        }
        bytemuck::pod_collect_to_vec::<u8, T>(&bytes)
    };
    buf.unmap();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// The clip coefficients put `Intrinsics::project(p)` at framebuffer coordinate + 0.5.
    #[test]
    fn clip_coefficients_follow_intrinsics_project() {
        let k = Intrinsics { fx: 500.0, fy: 480.0, cx: 300.7, cy: 250.2, width: 640, height: 480 };
        let c = proj_coeffs(&k);
        for p in [DVec3::new(0.1, -0.2, 1.5), DVec3::new(-0.4, 0.3, 0.7), DVec3::new(0.0, 0.0, 2.0)] {
            let (xn, yn) = ((c[0] * p.x + c[1] * p.z) / p.z, (c[2] * p.y + c[3] * p.z) / p.z);
            let fb = ((xn + 1.0) * 0.5 * k.width as f64, (1.0 - yn) * 0.5 * k.height as f64);
            let uv = k.project(p);
            assert!((fb.0 - (uv.x + 0.5)).abs() < 1e-9 && (fb.1 - (uv.y + 0.5)).abs() < 1e-9, "{p:?}: {fb:?} vs {uv:?}");
        }
    }
}
