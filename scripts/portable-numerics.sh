# Sourced by scripts/golden.sh (and so by the golden-value test): pins every library whose
# float results follow the CPU it runs on to one code path that every x86-64 CPU runs the same
# way, so golden values made on one machine reproduce bit for bit on another (issue 25;
# tests/golden/README.md says which of these changed the values on an AVX-512 machine).
#
# Each library picks its kernels from the CPU at run time; each of these settings caps that
# choice. None changes what is computed, only the order and width of float operations.

# Mesa's llvmpipe renders the cameras (MuJoCo through EGL): it JIT-compiles its shaders for the
# host's vector extensions. Hold it to SSE4.1 with 128-bit vectors (Mesa's docs/envvars.rst).
export GALLIUM_OVERRIDE_CPU_CAPS=sse4.1
export LP_NATIVE_VECTOR_WIDTH=128

# libtorch (the policy and the text encoder): ATen's kernels compiled without AVX, MKL's
# conditional numerical reproducibility in its CPU-independent mode, oneDNN held to SSE4.1.
export ATEN_CPU_CAPABILITY=default
export MKL_CBWR=COMPATIBLE
export ONEDNN_MAX_CPU_ISA=SSE41

# numpy (the simulator's scripted experts and observations): only its baseline kernels. Names
# numpy does not dispatch on this machine are ignored.
export NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX2 FMA3 AVX F16C"

# glibc's libm (exp, log, pow, sin, ... as Rust's f32/f64 methods and numpy's baseline loops
# call them) picks FMA or AVX2 variants of each function by the CPU; its tunables can hide
# those features so every CPU takes the SSE2 variants.
export GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-FMA4,-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD
