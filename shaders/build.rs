//! Compiles every `glsl/*.comp` to SPIR-V with shaderc: `#include` resolved
//! from `glsl/` only, warnings as errors, Vulkan 1.2 target. The SPIR-V is
//! embedded in the crate (see `src/lib.rs`).

use std::path::{Path, PathBuf};

fn main() {
    let glsl =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("manifest dir")).join("glsl");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("out dir"));
    println!("cargo:rerun-if-changed={}", glsl.display());
    let compiler = shaderc::Compiler::new().expect("shaderc compiler");
    let mut entries: Vec<PathBuf> = std::fs::read_dir(&glsl)
        .expect("read shaders/glsl")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    for path in &entries {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    for path in entries
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "comp"))
    {
        compile(&compiler, &glsl, path, &out);
    }
}

fn compile(compiler: &shaderc::Compiler, root: &Path, path: &Path, out: &Path) {
    let source = std::fs::read_to_string(path).expect("read shader");
    let name = path
        .file_name()
        .expect("file name")
        .to_string_lossy()
        .to_string();
    let mut options = shaderc::CompileOptions::new().expect("shaderc options");
    options.set_target_env(
        shaderc::TargetEnv::Vulkan,
        shaderc::EnvVersion::Vulkan1_2 as u32,
    );
    options.set_source_language(shaderc::SourceLanguage::GLSL);
    options.set_optimization_level(shaderc::OptimizationLevel::Performance);
    options.set_warnings_as_errors();
    options.set_generate_debug_info();
    let root = root.to_path_buf();
    options.set_include_callback(move |requested, _kind, from, _depth| {
        let file = root.join(requested);
        // Only files directly in shaders/glsl may be included.
        if file.parent() != Some(root.as_path()) {
            return Err(format!(
                "{from}: #include \"{requested}\" must name a file in shaders/glsl"
            ));
        }
        std::fs::read_to_string(&file)
            .map(|content| shaderc::ResolvedInclude {
                resolved_name: file.display().to_string(),
                content,
            })
            .map_err(|e| format!("{from}: #include \"{requested}\": {e}"))
    });
    let artifact = compiler
        .compile_into_spirv(
            &source,
            shaderc::ShaderKind::Compute,
            &name,
            "main",
            Some(&options),
        )
        .unwrap_or_else(|e| panic!("shader {name} failed to compile:\n{e}"));
    if artifact.get_num_warnings() > 0 {
        panic!("shader {name}: {}", artifact.get_warning_messages());
    }
    std::fs::write(out.join(format!("{name}.spv")), artifact.as_binary_u8()).expect("write spv");
}
