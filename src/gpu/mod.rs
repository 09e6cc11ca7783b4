//! GPU runtime and WGSL kernels (wgpu): see the module docs once written.
