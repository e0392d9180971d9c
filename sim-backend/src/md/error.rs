//! Why a molecular-dynamics run was refused or stopped.

/// A configuration the engine will not run, or a run that left the physics it models.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MdError {
    #[error("md parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "time step {dt:.6e} s is above the stability limit {limit:.6e} s (t_c/{min_divisor}); \
         raise dt_divisor to at least {min_divisor}"
    )]
    TimeStepTooLarge {
        dt: f64,
        limit: f64,
        min_divisor: f64,
    },
    #[error(
        "the contact is overdamped (gamma_n^2 = {gamma_n_sq:.4e} >= 2Y = {two_y:.4e} s^-2): \
         no binary contact time t_c exists, so no time step can be derived from it"
    )]
    Overdamped { gamma_n_sq: f64, two_y: f64 },
    #[error(
        "tangential damping too stiff for the step: 7 gamma_s dt = {rate_dt:.3} > {limit} \
         (lower gamma_s or raise dt_divisor)"
    )]
    TangentialTooStiff { rate_dt: f64, limit: f64 },
    #[error(
        "gap h = {h_over_sigma} sigma: the layer must be one sphere thick, sigma < h <= 2 sigma \
         (above 2 sigma one sphere can pass over another without touching it)"
    )]
    GapOutOfRange { h_over_sigma: f64 },
    #[error(
        "rho_2d = {rho_2d} leaves no room to place {n} spheres in one layer without overlap \
         (the densest placement found puts centres {spacing_over_sigma:.4} sigma apart)"
    )]
    TooDense {
        rho_2d: f64,
        n: usize,
        spacing_over_sigma: f64,
    },
    #[error(
        "box side {box_over_sigma:.3} sigma is below 3 neighbour cells ({min_over_sigma:.3} \
         sigma): use more particles or a lower rho_2d"
    )]
    BoxTooSmall {
        box_over_sigma: f64,
        min_over_sigma: f64,
    },
    #[error("drive refused: {reason} (Gamma = {gamma}, frequency = {frequency_hz} Hz)")]
    InvalidDrive {
        gamma: f64,
        frequency_hz: f64,
        reason: &'static str,
    },
    #[error("non-finite state at step {step}, particle {particle}")]
    NonFinite { step: u64, particle: usize },
    #[error("blow-up at step {step}, particle {particle}: {reason}")]
    BlowUp {
        step: u64,
        particle: usize,
        reason: &'static str,
    },
    #[error("measurement refused: {0}")]
    Measurement(&'static str),
    #[error("the layer is not steady after {cycles} cycles: its transient outlasts the pilots")]
    NotSteady { cycles: usize },
    #[error("abandoned: nobody waits for the result any more")]
    Abandoned,
    #[error("cannot start {threads} worker threads: {message}")]
    Threads { threads: usize, message: String },
}
