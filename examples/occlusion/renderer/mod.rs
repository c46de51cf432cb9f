//! A small triangle-mesh renderer for occluded environment lighting, layered on the crate:
//!
//! | module | holds |
//! | --- | --- |
//! | [`mesh`] | triangle meshes: OBJ loading (`tobj`), validation, procedural shapes |
//! | [`bvh`] | ray queries (closest hit, any hit) through an `obvhs` BVH, ray counting |
//! | [`camera`] | the pinhole camera |
//! | [`scene`] | meshes + materials (`Brdf`) + camera, bundled scenes, primary pass |
//! | [`lighting`] | the piecewise-constant map, light split, SG fit, samplers |
//! | [`bsdf`] | BRDF importance sampling |
//! | [`integrand`] | direct / one-bounce: what the rays along a direction return |
//! | [`estimators`] | MIS family and BQ over the visibility (per pixel) |
//! | [`fixed`] | the paper's fixed-direction estimators (precomputed plans) |
//! | [`lobe`] | lobe-adapted fixed directions (`LobeWarp`) with QMC and BMC plans per view bin |
//! | [`render`] | image passes, method list, the reference |
//! | [`metrics`] | per-pixel error metrics and heat maps |
//!
//! Shared with the other examples through `examples/common` (map I/O, images, plots,
//! progress bars). Used by `examples/occlusion/main.rs` and `tests/occlusion.rs`.
#![allow(dead_code)]

pub mod bsdf;
pub mod bvh;
pub mod camera;
pub mod estimators;
pub mod fixed;
pub mod integrand;
pub mod lighting;
pub mod lobe;
pub mod mesh;
pub mod metrics;
pub mod render;
pub mod scene;
