//! The GPU relighting pass (`shaders/relight.wgsl`) against the CPU
//! reference `fvv_core::relight::relight_texels`, texel for texel in 8-bit
//! sRGB. Needs a Vulkan or GL driver; CI installs Mesa's lavapipe (Debian
//! package mesa-vulkan-drivers).

mod support;

use glam::Vec3;

use fvv_core::relight::{KIND_EMPTY, KIND_OPEN, Lighting, MAX_LIGHTS};
use fvv_player::{RelightPass, RelightPassError, RelitTarget};
use support::{Diff, Input, compare, device, figure_input, render_cpu, render_gpu};

/// Mean ≤ 1/255 and max ≤ 4/255 per channel over the surface texels.
fn assert_close(what: &str, d: Diff) {
    eprintln!(
        "{what}: GPU vs CPU over {} surface texels: mean {:.4}/255, max {}/255",
        d.texels, d.mean, d.max
    );
    assert!(d.texels > 1000, "{what}: {} surface texels", d.texels);
    assert_eq!(d.not_opaque, 0, "{what}: surface texels with alpha < 1");
    assert!(
        d.mean <= 1.0,
        "{what}: mean difference {:.4}/255 (max {}/255)",
        d.mean,
        d.max
    );
    assert!(
        d.max <= 4,
        "{what}: max difference {}/255 (mean {:.4}/255)",
        d.max,
        d.mean
    );
}

/// The input really exercises what the comparison is meant to cover.
fn assert_exercised(input: &Input) {
    let s = &input.surface;
    let (mut shadowed, mut partly, mut zero_n, mut flipped) = (0, 0, 0, 0);
    for i in 0..s.len() {
        if s.kind[i] == KIND_EMPTY {
            continue;
        }
        let (p, n) = (s.position[i], s.normal[i]);
        if n == Vec3::ZERO {
            zero_n += 1;
        }
        if s.kind[i] == KIND_OPEN && n.dot(input.eye - p) < 0.0 {
            flipped += 1;
        }
        for sm in &input.shadows {
            let lit = sm.lit(p, n);
            if lit == 0.0 {
                shadowed += 1;
            } else if lit < 1.0 {
                partly += 1;
            }
        }
    }
    eprintln!(
        "{shadowed} texel-lights in shadow, {partly} partly, {zero_n} zero normals, {flipped} open-sheet flips"
    );
    assert!(shadowed > 1000 && partly > 100, "{shadowed} / {partly}");
    assert!(zero_n > 10 && flipped > 100, "{zero_n} / {flipped}");
    assert_eq!(input.lighting.lights.len(), 3);
}

#[test]
fn gpu_relighting_matches_the_cpu_reference() {
    let input = figure_input(512);
    assert_exercised(&input);
    let cpu = render_cpu(&input);
    // Vulkan (lavapipe) and GL (llvmpipe, the backend phones use) where
    // each exists.
    for (device, queue, adapter) in support::devices() {
        let gpu = render_gpu(&device, &queue, &input);
        assert_close(&format!("figure 512² on {adapter}"), compare(&gpu, &cpu));
    }
}

#[test]
fn an_empty_material_table_shades_with_the_default_material() {
    let (device, queue) = device();
    let mut input = figure_input(128);
    input.materials.clear();
    let gpu = render_gpu(&device, &queue, &input);
    assert_close("no materials", compare(&gpu, &render_cpu(&input)));
}

#[test]
fn empty_texels_are_transparent() {
    let (device, queue) = device();
    let input = figure_input(128);
    let gpu = render_gpu(&device, &queue, &input);
    let mut empty = 0;
    for (i, px) in gpu.chunks_exact(4).enumerate() {
        if input.surface.kind[i] == KIND_EMPTY {
            empty += 1;
            assert_eq!(px, [0, 0, 0, 0], "empty texel {i}");
        } else {
            assert_eq!(px[3], 255, "surface texel {i}");
        }
    }
    assert!(empty > 1000, "{empty} empty texels");
}

#[test]
fn a_light_change_rerenders_from_uniforms_alone() {
    let (device, queue) = device();
    let mut input = figure_input(128);
    let mut pass = RelightPass::new(&device, 128).expect("pass");
    support::upload(&mut pass, &queue, &input);
    let target = pass.create_target();
    let draw = |pass: &RelightPass, eye| {
        let mut enc =
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        pass.encode(&queue, &mut enc, eye, &target.view)
            .expect("encode");
        queue.submit([enc.finish()]);
        target.read_rgba8(&device, &queue).expect("read back")
    };
    let before = draw(&pass, input.eye);
    input.lighting.ambient = 0.05;
    input.lighting.lights[1].strength = 1.6;
    input.materials[3].kd = Vec3::new(0.1, 0.9, 0.4);
    input.eye = Vec3::new(-2.0, 1.0, 1.5);
    pass.update_lights(&queue, &input.lighting).expect("update");
    pass.set_materials(&queue, &input.materials);
    let after = draw(&pass, input.eye);
    assert_ne!(before, after);
    assert_close("after a light change", compare(&after, &render_cpu(&input)));
}

#[test]
fn a_2048_atlas_renders() {
    let (device, queue) = device();
    let input = figure_input(2048);
    let gpu = render_gpu(&device, &queue, &input);
    assert_close("figure 2048²", compare(&gpu, &render_cpu(&input)));
}

#[test]
fn mismatched_inputs_are_refused() {
    let (device, queue) = device();
    let input = figure_input(64);
    let mut pass = RelightPass::new(&device, 32).expect("pass");
    assert_eq!(
        pass.set_surface(&queue, &input.surface),
        Err(RelightPassError::Size {
            what: "surface",
            got: 64 * 64,
            want: 32 * 32
        })
    );
    assert!(matches!(
        pass.set_labels(&queue, &input.labels),
        Err(RelightPassError::Size {
            what: "label map",
            ..
        })
    ));
    assert!(matches!(
        pass.set_detail(&queue, &input.detail),
        Err(RelightPassError::Size {
            what: "detail map",
            ..
        })
    ));
    assert_eq!(
        pass.set_lighting(&queue, &input.lighting, &input.shadows[..2]),
        Err(RelightPassError::Shadows {
            lights: 3,
            shadows: 2
        })
    );
    let many = Lighting {
        lights: vec![input.lighting.lights[0]; MAX_LIGHTS + 1],
        ..input.lighting.clone()
    };
    assert_eq!(
        pass.set_lighting(&queue, &many, &input.shadows),
        Err(RelightPassError::TooManyLights(MAX_LIGHTS + 1))
    );
    assert_eq!(
        pass.update_lights(&queue, &input.lighting),
        Err(RelightPassError::Shadows {
            lights: 3,
            shadows: 0
        })
    );
    let wrong = RelitTarget::new(&device, 64);
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    assert!(matches!(
        pass.encode(&queue, &mut enc, Vec3::Z, &wrong.view),
        Err(RelightPassError::Target {
            width: 64,
            size: 32,
            ..
        })
    ));
    let max = device.limits().max_texture_dimension_2d;
    assert_eq!(
        RelightPass::new(&device, 0).err(),
        Some(RelightPassError::TextureSize { size: 0, max })
    );
    assert_eq!(
        RelightPass::new(&device, max + 1).err(),
        Some(RelightPassError::TextureSize { size: max + 1, max })
    );
}
