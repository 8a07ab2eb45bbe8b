"""Close the loop with measured data: find the residual, trace it to the effect the model
lacks, add it to the robot file, and report the error before and after.

Modules: :mod:`robot` (robot parameters, the ``grf_rs.Robot``), :mod:`views` (the residual's
physical views, on the Rust dynamics, and effect signatures), :mod:`attribution`
(fitting, ranking, deciding), :mod:`residual` (statistics and descriptions), :mod:`update`
(robot file, re-simulation), :mod:`retrain` (stage 1 on the updated simulation),
:mod:`signal_level` (two-column estimate logs), :mod:`bridge` (two-stage comparison),
:mod:`pipeline`, :mod:`report`, :mod:`plots`. The independent numpy simulator the tests run it
on lives with the tests (``tests/python/support/refsim.py``).

``report.json`` fields (all errors in N, on the held-out part unless said otherwise):

- ``kind``: ``"joint"`` (joint-state log) or ``"estimate"`` (two-column estimate log).
- ``measured``, ``robot``, ``robot_out``: input log (a list with several ``--measured``), current
  robot spec, updated robot TOML.
- ``samples``, ``duration_s``, ``sample_period_s``: log size (samples, s, s).
- ``split``: ``{"fit_s": [t0, t1], "heldout_s": [t1, t2]}``, the contiguous fit and held-out
  parts (s).
- ``decision``: one line: the identified effects with parameters, or ``"none significant"``.
- ``effects``: the selected effects in the order they were added, each
  ``{"name", "params": {name: value}, "uncertainty": {name: 1-sigma}, "unit",
  "heldout_gain" (N: held-out RMSE reduction when it was added), "heldout_gain_rel" (relative
  reduction of held-out MSE), "view_gain_rel" ({"joint", "momentum"}: relative MSE reduction per
  view), "driven_by" ("joint" | "momentum" | "both" | "estimate"), "in_robot_file" (false for
  effects outside the robot file's vocabulary, e.g. ``grf_offset``), "confidence" ("high" when
  the final model explains at least 70 % of the baseline's structured residual and no
  equivalent alternative exists, else "low"), "equivalent" (confounded alternatives that fit
  the held-out part as well, e.g. hip vs knee Coulomb friction, whose vertical-GRF signatures
  differ only through the leg's geometry), "role" ("identified" for a claim; "confounded"
  when an equivalent alternative exists: then nothing of the set is claimed, the entry also
  has "confounded_with" and "combination" (the combination of the set the data determines,
  ``{"coefficients", "value", "unit", "text"}``), and stays in the robot file, which carries
  that combination)}``. Each equivalent alternative is also listed as its own entry with
  "role" "alternative", "alternative_to" (the selected effect it cannot be told from), its own
  single-effect fit's parameter, uncertainty and held-out gain, confidence "low" and
  "in_robot_file" false: the logs support either reading. Parameters are SI: N m (Coulomb), N m s/rad
  (viscous), N (guide friction, offsets), kg (mass), s (delay, lag), 1 (torque scale, gain).
- ``timing_alignment``: ``{name: value}`` (s) for a selected ``state_delay`` or ``sensor_lag``
  of at most 2 samples: at the log's timing resolution such a shift is what logging conventions
  leave (a driver logs the load cell read at a tick with the torque commanded at that tick), so
  it is applied in the after model but not reported as an effect nor written to the robot file.
- ``rmse_before``, ``rmse_after``, ``r2_before``, ``r2_after``: the model-based GRF error of
  the current and the updated model (joint logs: both physical views stacked over every log's
  held-out stance rows; with no stance rows at all, the joint-torque views, ``rmse_unit`` "N m";
  estimate logs: the stage-1 estimate and its corrected version), RMSE in N and R^2.
- ``logs``: per log (joint logs) its ``name``, ``samples``, ``split``, ``stance_rows``,
  ``off_ground_rows`` and ``views``: per view with held-out rows (``joint``, ``momentum``,
  ``hip_torque``, ``knee_torque``) ``{"before", "after"}`` statistics as in ``views``, ``unit``
  and ``rows``: before/after per log and per view.
- ``identifiability``: from the fit's design matrix: ``design`` (the final model's linear
  effects: normalised singular values, condition, near-singular directions), ``bootstrap_corr``
  (correlation of the bootstrap estimates per pair), ``confounded`` (per confounded set: its
  ``effects``, the determined ``combination``, ``bootstrap_corr`` and ``design`` of the set
  fitted together, ``in_robot_file_as``), ``view_weights`` and ``view_noise`` (the torque
  views' weight against the GRF views, each view's noise in N or N m).
- ``experiments``: proposed separating experiments, each ``{"for", "why", "trajectory" (the
  file written into the output directory), "record" and "robot" (command lines recording it),
  "then" (the close-loop run that uses it)}``.
- ``unexplained``: what the residual after the update still looks like (RMS, bias, its
  low-frequency "structured" and high-frequency "noise" parts, strongest correlations, time
  shift, concentration at velocity reversals, dominant frequency), prefixed "nothing
  material" or "Remains".
- ``explained_structured_share``: share of the baseline's structured MSE the update explains.
- ``views``: per view (``joint``, ``momentum``, ``hip_torque``/``knee_torque`` for off-ground
  rows, each from the log holding most of its rows; ``stage1`` when a stage-1 model is given;
  ``estimate`` for estimate logs) ``{"before", "after"}`` statistics: ``rmse``, ``bias``,
  ``std``, ``r2``, ``structured_rmse``, ``noise_rmse``, ``corr`` (with velocity signs,
  velocities, accelerations, torques), ``shift_ms``/``shift_rmse`` (best time shift of the
  prediction and the RMSE it would leave), ``rate_corr``/``rate_corr_lag_ms``
  (cross-correlation with the prediction's rate), ``dominant_hz``, ``bands`` (variance share
  per frequency band), ``reversal_ratio``.
- ``estimators``: before/after ``rmse_*``/``r2_*`` of ``model_joint``, ``model_momentum``,
  ``model_resimulated`` (the held-out motion re-simulated with the current/updated model in the
  reference simulator), ``stage1`` and ``two_stage`` (with stage-1 weights: the network trained
  on the current/updated model's simulation, and a bridge trained on the fit part);
  estimate logs: ``stage1_raw`` and ``bridge`` (before: bridge on the raw estimate; after: the
  bridge fed the corrected estimate and the identified direction state).
- ``candidates``: every single effect and pairs of the most promising ones, each with
  ``params``, ``uncertainty``, ``heldout_rmse``, ``heldout_gain`` (N), ``heldout_gain_rel``,
  ``view_gain_rel``, ``physical`` (parameter sign allowed by the robot file).
- ``steps``: the forward selection's steps (added effect, relative gain, criterion; the last
  one names the best rejected candidate).
- ``confounded``: pairs of effects whose signatures are nearly collinear on this log.
- ``n_eff``: effective number of independent held-out samples used by the criterion.
- ``resim``, ``retrain``, ``stage1``: details of re-simulation, re-training and stage-1 scores.
- ``updated_effects``: the effects written to ``robot_out``.
- ``plots``: file names of the plots in the output directory.
- ``notes``: remarks (estimate logs: interpretation).
- ``timing``: ``analysis_s`` (views, attribution, decision), ``retrain_s``, ``bridge_s``,
  ``total_s``, ``command_s`` (s).
"""
