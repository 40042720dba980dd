//! The denoiser backend: a small trait, and its ONNX Runtime implementation through `ort`
//! (`load-dynamic`: the shared library is loaded at run time from `ORT_DYLIB_PATH` or discovered).

use super::card::ModelCard;
use ort::session::Session;
use ort::value::TensorRef;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// Why the denoiser could not run.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DenoiserError {
    #[error(transparent)]
    Library(LibraryError),
    #[error("cannot load the ONNX model {path}: {reason}")]
    Load { path: String, reason: String },
    #[error(transparent)]
    Card(#[from] std::sync::Arc<super::card::CardError>),
    #[error("batch input `{name}` has {input} values, expected {required}")]
    SizeMismatch {
        name: &'static str,
        input: usize,
        required: usize,
    },
    #[error("ONNX Runtime failed: {0}")]
    Run(String),
}

/// One batched call: B samples, flattened row-major, shapes as in DESIGN.md §4.
#[derive(Debug, Clone, Copy)]
pub struct DenoiserBatch<'a> {
    pub batch: usize,
    /// [B, T, C]
    pub sample: &'a [f32],
    /// [B]
    pub timestep: &'a [i64],
    /// [B, 4N]
    pub embodiment: &'a [f32],
    /// [B, K]
    pub task: &'a [f32],
}

/// Predicts the clean trajectory x0 [B, T, C] from a batch. Owned by one thread (the engine loop).
pub trait Denoiser: Send {
    fn denoise(&mut self, batch: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError>;
    /// Waypoints per sample.
    fn horizon(&self) -> usize;
    /// Channels per waypoint.
    fn channels(&self) -> usize;
}

/// How to run the ONNX model.
#[derive(Debug, Clone)]
pub struct OrtOptions {
    /// Intra-op threads of the session (1 keeps latency predictable on small machines).
    pub intra_threads: usize,
    /// Use the CUDA execution provider (needs the `cuda` feature and the onnxruntime-gpu library).
    pub cuda: bool,
}

impl Default for OrtOptions {
    fn default() -> Self {
        OrtOptions {
            intra_threads: 1,
            cuda: false,
        }
    }
}

/// Install instructions, part of every "library not found" error.
pub const ORT_INSTALL_HINT: &str = "ONNX Runtime 1.31 is loaded at run time. Install it with `pip install onnxruntime==1.31.1` \
(or `make venv`, which creates .venv with it) and set ORT_DYLIB_PATH to the library inside the wheel, e.g. \
.venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1";

/// Where to look for the shared library when `ORT_DYLIB_PATH` is not set: beside the executable
/// (`lib/`), the container layout (`/opt/deft/lib`), and a `.venv` in the working directory or above.
pub fn discover_library() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH")
        && !p.is_empty()
    {
        return Some(PathBuf::from(p));
    }
    let mut dirs: Vec<PathBuf> = Vec::new();
    if let Ok(exe) = std::env::current_exe()
        && let Some(d) = exe.parent()
    {
        dirs.push(d.join("lib"));
        dirs.push(d.to_path_buf());
    }
    dirs.push(PathBuf::from("/opt/deft/lib"));
    let mut here = std::env::current_dir().ok();
    while let Some(d) = here {
        if let Ok(entries) = std::fs::read_dir(d.join(".venv/lib")) {
            for e in entries.flatten() {
                dirs.push(e.path().join("site-packages/onnxruntime/capi"));
            }
        }
        here = d.parent().map(Path::to_path_buf);
    }
    dirs.into_iter().find_map(|d| {
        let mut libs: Vec<PathBuf> = std::fs::read_dir(&d)
            .ok()?
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so"))
            })
            .collect();
        libs.sort();
        libs.pop()
    })
}

/// Why the ONNX Runtime library could not be loaded (every variant says how to install it).
#[derive(Debug, Clone, thiserror::Error)]
pub enum LibraryError {
    #[error("ONNX Runtime shared library not found. {ORT_INSTALL_HINT}")]
    NotFound,
    #[error("ORT_DYLIB_PATH={} does not exist. {ORT_INSTALL_HINT}", path.display())]
    Missing { path: PathBuf },
    #[error("cannot load ONNX Runtime from {}: {source}. {ORT_INSTALL_HINT}", path.display())]
    Load {
        path: PathBuf,
        #[source]
        source: Arc<ort::LoadDynamicError>,
    },
    #[error("ONNX Runtime environment: {0}")]
    Environment(#[source] Arc<ort::Error>),
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, LibraryError>> = OnceLock::new();

/// Load the ONNX Runtime library once per process (from `ORT_DYLIB_PATH` or discovery) and build
/// the environment. A missing library is an error that says how to install it, never a panic.
pub fn environment() -> Result<ort::environment::Environment, DenoiserError> {
    ENVIRONMENT
        .get_or_init(|| {
            let path = discover_library().ok_or(LibraryError::NotFound)?;
            if !path.exists() {
                return Err(LibraryError::Missing { path });
            }
            let builder = ort::init_from(&path).map_err(|e| LibraryError::Load {
                path: path.clone(),
                source: Arc::new(e),
            })?;
            builder
                .with_name("deft")
                .build()
                .map_err(|e| LibraryError::Environment(Arc::new(e)))
        })
        .clone()
        .map_err(DenoiserError::Library)
}

/// The ONNX Runtime denoiser. `Session::run` takes `&mut self`: the engine loop owns it.
pub struct OrtDenoiser {
    session: Session,
    horizon: usize,
    channels: usize,
}

fn outlet_spec(o: &ort::value::Outlet) -> (String, String, Vec<i64>) {
    let dtype = match o.dtype().tensor_type() {
        Some(ort::value::TensorElementType::Float32) => "float32".to_string(),
        Some(ort::value::TensorElementType::Int64) => "int64".to_string(),
        Some(other) => format!("{other:?}").to_lowercase(),
        None => "not a tensor".to_string(),
    };
    let shape = o
        .dtype()
        .tensor_shape()
        .map(|s| s.iter().copied().collect())
        .unwrap_or_default();
    (o.name().to_string(), dtype, shape)
}

impl OrtDenoiser {
    /// Load the card's ONNX file and check its inputs and outputs against the card.
    pub fn load(card: &ModelCard, options: &OrtOptions) -> Result<Self, DenoiserError> {
        let env = environment()?;
        let path = card.onnx_path();
        let load_err = |reason: String| DenoiserError::Load {
            path: path.display().to_string(),
            reason,
        };
        let builder = Session::builder(&env).map_err(|e| load_err(e.to_string()))?;
        let builder = builder
            .with_intra_threads(options.intra_threads.max(1))
            .map_err(|e| load_err(e.to_string()))?;
        let mut builder = builder
            .with_inter_threads(1)
            .map_err(|e| load_err(e.to_string()))?;
        #[cfg(feature = "cuda")]
        if options.cuda {
            builder = builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
                .map_err(|e| load_err(e.to_string()))?;
        }
        #[cfg(not(feature = "cuda"))]
        if options.cuda {
            return Err(load_err(
                "this binary was built without the `cuda` feature".into(),
            ));
        }
        let session = builder
            .commit_from_file(&path)
            .map_err(|e| load_err(e.to_string()))?;
        let inputs: Vec<_> = session.inputs().iter().map(outlet_spec).collect();
        let outputs: Vec<_> = session.outputs().iter().map(outlet_spec).collect();
        card.check_io(&inputs, &outputs)
            .map_err(|e| DenoiserError::Card(std::sync::Arc::new(e)))?;
        Ok(OrtDenoiser {
            session,
            horizon: card.horizon,
            channels: card.channels(),
        })
    }
}

impl Denoiser for OrtDenoiser {
    fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
        let (n, t, c) = (b.batch, self.horizon, self.channels);
        let checks: [(&'static str, usize, usize); 4] = [
            ("sample", b.sample.len(), n * t * c),
            ("timestep", b.timestep.len(), n),
            ("embodiment", b.embodiment.len(), n * 2 * c),
            ("task", b.task.len(), n * 2),
        ];
        for (name, input, required) in checks {
            if input != required && !(name == "task" && n > 0 && input % n == 0) {
                return Err(DenoiserError::SizeMismatch {
                    name,
                    input,
                    required,
                });
            }
        }
        let k = b.task.len() / n.max(1);
        let run = |e: ort::Error| DenoiserError::Run(e.to_string());
        let sample = TensorRef::from_array_view(([n, t, c], b.sample)).map_err(run)?;
        let timestep = TensorRef::from_array_view(([n], b.timestep)).map_err(run)?;
        let embodiment = TensorRef::from_array_view(([n, 2 * c], b.embodiment)).map_err(run)?;
        let task = TensorRef::from_array_view(([n, k], b.task)).map_err(run)?;
        let outputs = self
            .session
            .run(ort::inputs!["sample" => sample, "timestep" => timestep, "embodiment" => embodiment, "task" => task])
            .map_err(run)?;
        let (_, data) = outputs["x0"].try_extract_tensor::<f32>().map_err(run)?;
        if data.len() != n * t * c {
            return Err(DenoiserError::SizeMismatch {
                name: "x0",
                input: data.len(),
                required: n * t * c,
            });
        }
        Ok(data.to_vec())
    }

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn channels(&self) -> usize {
        self.channels
    }
}
