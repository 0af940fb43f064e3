//! The learner's flags, shared by `train` and `bench-update`: each overrides one field of
//! [`LearnerConfig::main_job`], where every default is defined (`train --print-config` shows
//! them), so the two commands build the same learner unless told otherwise.

use super::*;

/// Learner settings; every one of `algorithm.md` has a flag. Unset: the main job's.
#[derive(clap::Args, Debug, Default)]
pub(crate) struct LearnerArgs {
    /// Discount of the future-state distribution: positives lie a geometric number of steps
    /// ahead, 1/(1 − γ) on average (100 at the paper's 0.99, truncated by the episode's end).
    /// 0.95 ended within the seeds' range of 0.99 on the main job (results/main-job).
    #[arg(long)]
    gamma: Option<f64>,
    /// Minibatch rows (the paper's: 128 for visa, 256 otherwise).
    #[arg(long)]
    batch: Option<usize>,
    /// Hidden widths of every MLP (the actor, and the critics unless --critic-hidden is
    /// given), comma-separated. The main job's 256,256,256 has one layer more than the
    /// paper's: on the main job it lifted success from 76.75 % to over 80 %
    /// (results/main-job), where a deeper critic alone did not. It costs about 1.5× the time
    /// per update, and the exported actor's inference about twice as long (20 µs median on
    /// the project's VM, against a 100 ms control period).
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    /// Hidden widths of the critics' networks (ψ, φ, φ̂; C-learning's classifiers),
    /// comma-separated, where they differ from the actor's: the critic grows while the
    /// exported policy, and so the robot's inference time, stays the same. Default: --hidden.
    #[arg(long, value_delimiter = ',')]
    critic_hidden: Option<Vec<usize>>,
    /// Representation width of ψ, φ, φ̂ (64).
    #[arg(long)]
    repr: Option<usize>,
    /// Learning rate of every network (3e-4), overridden per network below.
    #[arg(long)]
    lr: Option<f32>,
    /// Critic learning rate.
    #[arg(long)]
    lr_critic: Option<f32>,
    /// Actor learning rate.
    #[arg(long)]
    lr_actor: Option<f32>,
    /// Entropy-temperature learning rate.
    #[arg(long)]
    lr_alpha: Option<f32>,
    /// Entropy temperature: `auto` (the default) tunes it toward --target-entropy, a number
    /// fixes it (CRL's original: 0).
    #[arg(long)]
    alpha: Option<String>,
    /// Target entropy of the automatic tuning (0).
    #[arg(long)]
    target_entropy: Option<f32>,
    /// Fraction of the actor's goals taken from other episodes (0.5).
    #[arg(long)]
    random_goal_frac: Option<f64>,
    /// λ of ViSA's CLUB term (1).
    #[arg(long)]
    lambda: Option<f32>,
    /// Weight of CPC's logsumexp² term (crl-cpc, visa; 0.01).
    #[arg(long)]
    lse_coef: Option<f32>,
    /// The reading of ViSA's I_SaFE objective (../shared/docs/algorithm.md, "Sign reading"):
    /// `boosted` (the default: maximise I_NCE(L_va) + I_NCE(L_v); I_CLUB is only reported);
    /// `factorcl` (boosted, and λ·I_CLUB of a separate critic fitted by InfoNCE in its own
    /// optimiser and frozen for the encoders); `conditional` (boosted, and λ times a CLUB on
    /// ψᵀφ̂ whose negatives are other augmented states of the same positive, into ψ only);
    /// `ours` (I_BO + I_NCE − λ·I_CLUB with every gradient: degenerate, since I_NCE − I_CLUB
    /// ignores the positives, so L_va goes flat and ViSA becomes CRL); `literal` (eq. 14 as
    /// printed: divergent, unbounded in the logits' scale). `--safe-sign` is its old name.
    /// `factorcl` and `conditional` add work to an update (`visa-train/PERF.md`).
    #[arg(long, alias = "safe-sign", value_name = "OBJECTIVE")]
    safe: Option<SafeObjective>,
    /// Augmented-state distribution: strong (the default), weak, middle, random-time,
    /// random-goal, only-augment.
    #[arg(long, value_parser = parse_aug)]
    aug: Option<Augmentation>,
    /// Matrix-product precision of the learner updates: auto (the default: bf16 where the
    /// CPU has Intel AMX, else f32), f32, or bf16 (inputs rounded to bfloat16, f32 sums; about
    /// twice as fast with AMX, emulated and slower without). Stored in the run; `--resume`
    /// takes a new one, so a run can move to a machine without AMX. Acting, evaluation and
    /// the exported model always run in f32.
    #[arg(long, value_parser = parse_precision)]
    pub(crate) precision: Option<Precision>,
    /// Harmonics cos 2ᵏθ, sin 2ᵏθ (k = 1…K) of the valve angle added to the contrastive
    /// critic's inputs (the state's valve and every goal), for a critic that resolves goals
    /// finely; the actor's inputs and the exported model do not change. 0: the paper's
    /// critic. Default: 3 for the contrastive learners (visa, crl-cpc, crl-nce), else 0. With
    /// the claw's symmetry the main job's success rose from 61–69 % to 70–81.5 % over three
    /// seeds (results/main-job).
    #[arg(long, value_name = "K")]
    angle_octaves: Option<usize>,
    /// Train on each sampled transition as it was collected only. By default each minibatch
    /// row is shown in one of the claw's three symmetric poses (fingers moved round by one,
    /// valve and goals turned by −120°, drawn per row): three times the scenes from the same
    /// env steps. The exported model is the same either way.
    #[arg(long)]
    no_symmetry: bool,
}

impl LearnerArgs {
    /// The main job's learner for `algo`, sized for `dims` ([`LearnerConfig::main_job_on`]),
    /// with the flags given applied.
    pub(crate) fn learner(&self, algo: Algo, dims: visa_train::env::Dims) -> Result<LearnerConfig> {
        if let (Some(safe), false) = (self.safe, algo == Algo::Visa) {
            bail!("--safe {safe} chooses ViSA's objective; --algo {algo} has none");
        }
        let mut c = LearnerConfig::main_job_on(algo, dims);
        let set = |dst: &mut f32, v: Option<f32>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        let (n, o, s, j) = (&mut c.networks, &mut c.optimiser, &mut c.sampling, &mut c.objective);
        n.hidden = self.hidden.clone().unwrap_or(std::mem::take(&mut n.hidden));
        n.critic_hidden = self.critic_hidden.clone().or(n.critic_hidden.take());
        n.repr = self.repr.unwrap_or(n.repr);
        n.angle_octaves = self.angle_octaves.unwrap_or(n.angle_octaves);
        for lr in [&mut o.lr_critic, &mut o.lr_actor, &mut o.lr_alpha] {
            set(lr, self.lr);
        }
        set(&mut o.lr_critic, self.lr_critic);
        set(&mut o.lr_actor, self.lr_actor);
        set(&mut o.lr_alpha, self.lr_alpha);
        match self.alpha.as_deref() {
            None | Some("auto") => {}
            Some(v) => {
                o.alpha = Some(
                    v.parse::<f32>()
                        .map_err(|_| anyhow::anyhow!("--alpha must be `auto` or a number, got `{v}`"))?,
                )
            }
        }
        set(&mut o.target_entropy, self.target_entropy);
        s.batch = self.batch.unwrap_or(s.batch);
        s.gamma = self.gamma.unwrap_or(s.gamma);
        s.aug = self.aug.unwrap_or(s.aug);
        s.symmetry &= !self.no_symmetry;
        j.random_goal_frac = self.random_goal_frac.unwrap_or(j.random_goal_frac);
        set(&mut j.lambda_club, self.lambda);
        set(&mut j.lse_coef, self.lse_coef);
        j.safe = self.safe.unwrap_or(j.safe);
        c.precision = self.precision.unwrap_or(c.precision);
        Ok(c)
    }

    /// The learner flags given, but `--precision` (which `--resume` applies).
    pub(crate) fn given_except_precision(&self) -> Vec<&'static str> {
        [
            ("--gamma", self.gamma.is_some()),
            ("--batch", self.batch.is_some()),
            ("--hidden", self.hidden.is_some()),
            ("--critic-hidden", self.critic_hidden.is_some()),
            ("--repr", self.repr.is_some()),
            ("--lr", self.lr.is_some()),
            ("--lr-critic", self.lr_critic.is_some()),
            ("--lr-actor", self.lr_actor.is_some()),
            ("--lr-alpha", self.lr_alpha.is_some()),
            ("--alpha", self.alpha.is_some()),
            ("--target-entropy", self.target_entropy.is_some()),
            ("--random-goal-frac", self.random_goal_frac.is_some()),
            ("--lambda", self.lambda.is_some()),
            ("--lse-coef", self.lse_coef.is_some()),
            ("--safe", self.safe.is_some()),
            ("--aug", self.aug.is_some()),
            ("--angle-octaves", self.angle_octaves.is_some()),
            ("--no-symmetry", self.no_symmetry),
        ]
        .into_iter()
        .filter(|(_, g)| *g)
        .map(|(f, _)| f)
        .collect()
    }
}
