//! Explicit bind-group layouts, one per shader family, and a cache of compute pipelines
//! keyed by (shader, entry point, specialisation constants). Each layout below lists its
//! bindings in the order of the `@binding` comments in the shader.

use super::shaders;
use anyhow::{anyhow, Result};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// How a kernel sees one binding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// `var<storage, read>`
    Read,
    /// `var<storage, read_write>`
    ReadWrite,
    /// `var<uniform>`
    Uniform,
    /// `var<uniform>` bound with a dynamic offset (the sampler's step table).
    UniformDynamic,
}

use Slot::*;

/// Bytes between two entries of a step table (the largest offset alignment WebGPU allows).
pub const STEP_STRIDE: u64 = 256;

/// The shader families and their bind groups. Group 1, where present, is the step table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Family {
    Linear,
    GroupNorm,
    Act,
    TimeEmbed,
    Noise,
    Ddim,
    Reduce,
    ConvNet,
}

impl Family {
    pub const ALL: [Family; 8] = [Family::Linear, Family::GroupNorm, Family::Act, Family::TimeEmbed, Family::Noise, Family::Ddim, Family::Reduce, Family::ConvNet];

    pub fn shader(self) -> &'static str {
        match self {
            Family::Linear => "linear.wgsl",
            Family::GroupNorm => "groupnorm.wgsl",
            Family::Act => "act.wgsl",
            Family::TimeEmbed => "time_embed.wgsl",
            Family::Noise => "philox.wgsl",
            Family::Ddim => "ddim.wgsl",
            Family::Reduce => "reduce.wgsl",
            Family::ConvNet => "convnet.wgsl",
        }
    }

    /// Group 0's bindings.
    pub fn slots(self) -> &'static [Slot] {
        match self {
            // x (M,K), w (N,K), bias (N), add1 (R1,N), add2 (R2,N), y (M,N), params
            Family::Linear => &[Read, Read, Read, Read, Read, ReadWrite, Uniform],
            // x (B,C), gamma (C), beta (C), out (B,C), params
            Family::GroupNorm => &[Read, Read, Read, ReadWrite, Uniform],
            // x (n), out (n), params
            Family::Act => &[Read, ReadWrite, Uniform],
            // t (T), freqs (half), out (T, 2 half), params
            Family::TimeEmbed => &[Read, Read, ReadWrite, Uniform],
            // normals (n), raw words (4 blocks), params
            Family::Noise => &[ReadWrite, ReadWrite, Uniform],
            // x (FK,3N), eps (FK,3N), prev (FK,3N), streams (F), params
            Family::Ddim => &[ReadWrite, Read, Read, Read, Uniform],
            // x (FK,3N), mean (F,3N), spread (F), params
            Family::Reduce => &[Read, ReadWrite, ReadWrite, Uniform],
            // x (N,H,W,C), w (weights, or the second addend), b (C), y (N,H',W',C'), params
            Family::ConvNet => &[Read, Read, Read, ReadWrite, Uniform],
        }
    }

    /// Whether group 1 (the step table) is part of the layout.
    pub fn uses_step(self) -> bool {
        matches!(self, Family::Linear | Family::Ddim)
    }
}

fn entry(binding: u32, slot: Slot) -> wgpu::BindGroupLayoutEntry {
    let ty = match slot {
        Read => wgpu::BufferBindingType::Storage { read_only: true },
        ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
        Uniform | UniformDynamic => wgpu::BufferBindingType::Uniform,
    };
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: slot == UniformDynamic, min_binding_size: None },
        count: None,
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Hash)]
struct Key {
    family: Family,
    entry: &'static str,
    /// Specialisation constants (WGSL `override`s), sorted by name.
    constants: Vec<(&'static str, u32)>,
}

struct FamilyLayout {
    group0: wgpu::BindGroupLayout,
    pipeline: wgpu::PipelineLayout,
}

/// Layouts made once per device; shader modules and pipelines made on first use.
pub struct PipelineCache {
    families: HashMap<Family, FamilyLayout>,
    step: wgpu::BindGroupLayout,
    modules: Mutex<HashMap<Family, Arc<wgpu::ShaderModule>>>,
    pipelines: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
}

impl PipelineCache {
    pub fn new(device: &wgpu::Device) -> PipelineCache {
        let step = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("step table"), entries: &[entry(0, UniformDynamic)] });
        let families = Family::ALL
            .iter()
            .map(|&f| {
                let entries: Vec<_> = f.slots().iter().enumerate().map(|(i, s)| entry(i as u32, *s)).collect();
                let group0 = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(f.shader()), entries: &entries });
                let groups: Vec<Option<&wgpu::BindGroupLayout>> = if f.uses_step() { vec![Some(&group0), Some(&step)] } else { vec![Some(&group0)] };
                let pipeline = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor { label: Some(f.shader()), bind_group_layouts: &groups, immediate_size: 0 });
                (f, FamilyLayout { group0, pipeline })
            })
            .collect();
        PipelineCache { families, step, modules: Mutex::new(HashMap::new()), pipelines: Mutex::new(HashMap::new()) }
    }

    pub fn group0(&self, f: Family) -> &wgpu::BindGroupLayout {
        &self.families[&f].group0
    }

    pub fn step_layout(&self) -> &wgpu::BindGroupLayout {
        &self.step
    }

    fn module(&self, device: &wgpu::Device, f: Family) -> Result<Arc<wgpu::ShaderModule>> {
        let mut modules = self.modules.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(m) = modules.get(&f) {
            return Ok(m.clone());
        }
        let src = shaders::source(f.shader())?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let m = device.create_shader_module(wgpu::ShaderModuleDescriptor { label: Some(f.shader()), source: wgpu::ShaderSource::Wgsl(src.into()) });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(anyhow!("shaders/{}: does not compile: {e}", f.shader()));
        }
        let m = Arc::new(m);
        modules.insert(f, m.clone());
        Ok(m)
    }

    /// The pipeline of `entry` in family `f`'s shader with the given overrides.
    pub fn get(&self, device: &wgpu::Device, f: Family, entry: &'static str, constants: &[(&'static str, u32)]) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut constants = constants.to_vec();
        constants.sort();
        let key = Key { family: f, entry, constants };
        if let Some(p) = self.pipelines.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
            return Ok(p.clone());
        }
        let module = self.module(device, f)?;
        let consts: Vec<(&str, f64)> = key.constants.iter().map(|(n, v)| (*n, *v as f64)).collect();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let p = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: Some(&self.families[&f].pipeline),
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions { constants: &consts, zero_initialize_workgroup_memory: false },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(anyhow!("shaders/{}: entry point {entry:?} with {:?}: cannot make the pipeline: {e}", f.shader(), key.constants));
        }
        let p = Arc::new(p);
        self.pipelines.lock().unwrap_or_else(|e| e.into_inner()).insert(key, p.clone());
        Ok(p)
    }
}
