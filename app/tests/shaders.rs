//! Every WGSL file in `shaders/` parses and validates with naga, and the
//! uniform blocks mirrored in Rust (the studio's and the player's) have the
//! size the shader expects.

use std::path::PathBuf;

fn shaders() -> Vec<(PathBuf, naga::Module)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shaders");
    let mut out = Vec::new();
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "wgsl") {
            let src = std::fs::read_to_string(&path).expect("readable");
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
            naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::default(),
            )
            .validate(&module)
            .unwrap_or_else(|e| panic!("{}: {e:?}", path.display()));
            out.push((path, module));
        }
    }
    out
}

#[test]
fn all_shaders_validate() {
    let names: Vec<String> = shaders()
        .iter()
        .filter_map(|(p, _)| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    assert!(
        [
            "studio_mesh.wgsl",
            "blit.wgsl",
            "relight.wgsl",
            "layered.wgsl"
        ]
        .iter()
        .all(|n| names.iter().any(|m| m == n)),
        "{names:?}"
    );
}

fn module(name: &str) -> naga::Module {
    shaders()
        .into_iter()
        .find(|(p, _)| p.ends_with(name))
        .map(|(_, m)| m)
        .unwrap_or_else(|| panic!("{name}"))
}

/// Size of the WGSL struct `name` as naga lays it out.
fn wgsl_size(module: &naga::Module, name: &str) -> usize {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    let (handle, _) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("struct {name}"));
    layouter[handle].size as usize
}

#[test]
fn uniform_structs_match_their_rust_mirrors() {
    let module = module("studio_mesh.wgsl");
    assert_eq!(
        wgsl_size(&module, "Uniforms"),
        std::mem::size_of::<fvv_app::studio::view3d::Uniforms>()
    );
    let (vh, _) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some("VertexIn"))
        .expect("VertexIn");
    let naga::TypeInner::Struct { members, .. } = &module.types[vh].inner else {
        panic!("VertexIn is a struct");
    };
    assert_eq!(
        members.len(),
        3,
        "position, uv, normal as in view3d::Vertex"
    );
}

#[test]
fn relight_blocks_match_their_rust_mirrors() {
    use fvv_player::relight::{
        FrameBlock, LightBlock, LightingBlock, MaterialBlock, MaterialEntry,
    };
    let module = module("relight.wgsl");
    for (name, size) in [
        ("FrameBlock", std::mem::size_of::<FrameBlock>()),
        ("LightBlock", std::mem::size_of::<LightBlock>()),
        ("LightingBlock", std::mem::size_of::<LightingBlock>()),
        ("Material", std::mem::size_of::<MaterialEntry>()),
        ("MaterialBlock", std::mem::size_of::<MaterialBlock>()),
    ] {
        assert_eq!(wgsl_size(&module, name), size, "{name}");
    }
    // What phones allow: uniform blocks of at most 16 KiB.
    assert!(std::mem::size_of::<MaterialBlock>() <= 16 << 10);
}

#[test]
fn the_layered_view_block_matches_its_rust_mirror() {
    let module = module("layered.wgsl");
    let size = std::mem::size_of::<fvv_player::layered::ViewBlock>();
    assert_eq!(wgsl_size(&module, "View"), size);
    assert!(size <= 16 << 10);
}
