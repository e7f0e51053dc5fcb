//! What a process does once before it runs a SAC learner, and owns for the whole process:
//! glibc's reuse of freed memory, torch single-threaded on the CPU (the update splits its own
//! work over two threads), and the device: torch's CUDA library loaded where it may be used,
//! the device chosen and logged. The commands that start a learner call [`prepare`]; its
//! [`LearnerDevice`] is the proof, in the types, that they did.

use tch::Device;

/// The learner's device, chosen by [`prepare`] after the process-wide settings were made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LearnerDevice {
    device: Device,
}

impl LearnerDevice {
    /// The torch device.
    pub fn device(self) -> Device {
        self.device
    }
}

/// Makes the process-wide settings of a learner and picks its device for `device` = `"auto"`
/// (CUDA if torch sees a device, else the CPU), `"cpu"` or `"cuda"`, logged with what this
/// libtorch carries; `"cuda"` without a CUDA device is an error that says why. Idempotent.
pub fn prepare(device: &str) -> anyhow::Result<LearnerDevice> {
    keep_freed_heap();
    let loaded = if device == "cpu" { Err("not loaded (device = cpu)".to_string()) } else { load_torch_cuda() };
    // torch's hasCUDA is "the CUDA backend is loaded and finds a device".
    let libtorch = match loaded {
        Ok(()) if tch::utils::has_cuda() => format!(
            "torch's CUDA library is loaded (CUDA runtime {}, cuDNN {}), {} device(s) visible",
            cuda_version(tch::utils::version_cudart()),
            tch::utils::version_cudnn(),
            tch::Cuda::device_count()
        ),
        Ok(()) => "torch's CUDA library is loaded, but CUDA finds no device: no NVIDIA driver, or no GPU passed in"
            .to_string(),
        Err(why) => format!(
            "torch's CUDA library libtorch_cuda.so is {why}: a CPU-only libtorch or image (the learner-cuda image has it)"
        ),
    };
    let chosen = match device {
        "cpu" => Device::Cpu,
        "cuda" | "auto" if tch::Cuda::is_available() => Device::Cuda(0),
        "cuda" => anyhow::bail!(
            "device = \"cuda\", but torch sees no CUDA device ({libtorch}): check the NVIDIA driver (nvidia-smi) and, in a \
             container, that the GPU is passed in (docker: deploy/compose/gpu.yml or --gpus all; Kubernetes: nvidia.com/gpu); \
             or train on the CPU with --device cpu (or auto)"
        ),
        "auto" => Device::Cpu,
        other => anyhow::bail!("device = {other:?}; expected \"auto\", \"cpu\" or \"cuda\""),
    };
    if chosen == Device::Cpu {
        // The update splits its work into two halves of its own (`algo::sac::threads`); torch
        // splitting each small product over threads as well would only add synchronisation.
        tch::set_num_threads(1);
    }
    tracing::info!(
        "learner device: {} ({device} requested; {libtorch})",
        if chosen == Device::Cpu { "cpu" } else { "cuda:0" }
    );
    Ok(LearnerDevice { device: chosen })
}

/// Loads torch's CUDA library, which registers its CUDA backend. The binary links only
/// `libtorch_cpu` (nothing of the CUDA library is called by name, so the linker drops it), which
/// keeps one binary for CPU and CUDA images: CUDA is loaded here, when a device may use it.
fn load_torch_cuda() -> Result<(), String> {
    // SAFETY: dlopen with a NUL-terminated name; the handle is kept for the process's lifetime
    // (torch's backend stays registered); dlerror's message is copied at once.
    unsafe {
        if !libc::dlopen(c"libtorch_cuda.so".as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL).is_null() {
            return Ok(());
        }
        let e = libc::dlerror();
        Err(if e.is_null() {
            "missing".to_string()
        } else {
            format!("missing ({})", std::ffi::CStr::from_ptr(e).to_string_lossy())
        })
    }
}

/// `12080` -> `12.8`: CUDA's version numbers as people write them.
fn cuda_version(v: i64) -> String {
    format!("{}.{}", v / 1000, (v % 1000) / 10)
}

/// Makes glibc keep freed blocks for reuse instead of giving them back to the kernel. An update
/// allocates and frees dozens of 0.5 MB tensors; by default glibc maps each one fresh (or trims
/// the heap after it is freed), so every update paid page faults on zero-filled pages: about a
/// tenth of its time on CPU. The cost is that the learner keeps up to `TRIM` of freed heap.
fn keep_freed_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            /// Blocks up to this size come from the heap (glibc's largest allowed value).
            const MMAP: i32 = 32 << 20;
            /// Freed memory at the top of the heap kept before trimming.
            const TRIM: i32 = 512 << 20;
            // SAFETY: mallopt only sets allocator parameters; a refused value (0) changes nothing.
            unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP);
                libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM);
            }
        });
    }
}
