"""Shared fixtures."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import pytest
from hypothesis import settings

from simhelpers import small_config
from teapluck.runtime.config import Config
from teapluck.runtime.run import RunResult, run_sim

# Hypothesis's per-example deadline (200 ms) is a wall-clock limit: on a loaded 2-core machine it
# fails examples that are correct, so the property tests run without it (pytest-timeout bounds a hang)
settings.register_profile("teapluck", deadline=None)
settings.load_profile("teapluck")


@pytest.fixture
def sim_log(tmp_path: Path) -> Callable[..., tuple[Path, RunResult]]:
    # a protocol-1 finger: the host's force detectors stop the clamp, and the log
    # tests edit the force samples those detectors fire on
    def make(name: str = "run.mcap", cfg: Config | None = None) -> tuple[Path, RunResult]:
        path = tmp_path / name
        return path, run_sim(cfg or small_config(sim={"protocol": 1}), path)
    return make


@pytest.fixture(scope="session")
def dask_scheduler() -> str:
    """The address of one dask LocalCluster on 127.0.0.1 (two single-threaded
    worker processes, no dashboard) for the whole session; skipped, saying
    why, without the ``[cluster]`` extra."""
    from teapluck.vocab.cluster import dask_available

    if not dask_available():
        pytest.skip("dask.distributed is not installed (pip install 'teapluck[cluster]'): "
                    "the --executor dask tests did not run")
    from dask.distributed import LocalCluster

    from teapluck.vocab.cluster import local_cluster_options

    with LocalCluster(n_workers=2, **local_cluster_options()) as cluster:
        yield cluster.scheduler_address

# Tests that take seconds each (real-time links and firmware, subprocesses, model fits, long
# sim runs), from ``pytest --durations``: marked ``slow``, so the README's ``-m "not slow"``
# leaves them out (``.ci/run`` runs them too). A parametrized test is named without its ids.
SLOW_TESTS = frozenset({
    "tests/drivers/conformance/test_guard.py::test_force_limit_stops_opens_faults_and_latches",
    "tests/drivers/conformance/test_guard.py::test_guarded_close_stops_at_the_force_and_holds",
    "tests/drivers/conformance/test_motion.py::test_garbage_does_not_feed_the_watchdog",
    "tests/drivers/conformance/test_session.py::test_doc_examples_host_to_device",
    "tests/drivers/test_link_serial.py::test_one_percent_corruption_still_works",
    "tests/drivers/test_protocol_codec.py::test_garbage_interleaved",
    "tests/firmware/test_hostile.py::test_silent_host_watchdog_stops_the_motors_within_250_ms",
    "tests/firmware/test_loop.py::test_rig_selftest_passes",
    "tests/firmware/test_loop.py::test_teapluck_run_completes_plucks",
    "tests/replays/test_bad_logs.py::test_a_message_without_a_field_its_readers_need_is_skipped_and_named",
    "tests/replays/test_bad_logs.py::test_corrupted_chunk_is_skipped_and_reading_continues",
    "tests/replays/test_bad_logs.py::test_crc_mismatch_is_caught_by_every_walk",
    "tests/replays/test_bad_logs.py::test_newer_format_version_is_read_with_a_warning",
    "tests/replays/test_bad_logs.py::test_truncated_inside_a_chunk_recovers_its_prefix",
    "tests/replays/test_bad_logs.py::test_undecodable_force_and_motor_messages_are_skipped_and_reported",
    "tests/replays/test_check.py::test_changed_command_field_names_the_field",
    "tests/replays/test_check.py::test_check_dir_summary_and_status",
    "tests/replays/test_check.py::test_divergence_shows_inputs_and_outputs_around_it",
    "tests/replays/test_check.py::test_unknown_input_kind_is_lost_data",
    "tests/replays/test_golden.py::test_check_dir_cli",
    "tests/replays/test_golden.py::test_golden_log_replays_exactly",
    "tests/replays/test_golden.py::test_golden_logs_cover_every_event_kind",
    "tests/replays/test_hostile_payloads.py::test_a_bad_payload_is_skipped_counted_and_named_once",
    "tests/replays/test_hostile_payloads.py::test_save_skips_every_bad_payload",
    "tests/replays/test_log_fuzz.py::test_every_damaged_log_ends_with_a_message_and_a_defined_status",
    "tests/replays/test_log_fuzz.py::test_save_of_damaged_logs_ends_cleanly",
    "tests/replays/test_mcap_interop.py::test_rerun_mcap_convert_shows_camera_log_and_numbers",
    "tests/replays/test_mcap_interop.py::test_viewer_channels_say_what_the_teapluck_channels_say",
    "tests/replays/test_model_identity.py::test_check_refuses_a_changed_model_unless_asked",
    "tests/replays/test_model_identity.py::test_check_refuses_a_model_file_that_is_gone",
    "tests/replays/test_model_identity.py::test_log_records_the_model_and_check_accepts_the_same",
    "tests/replays/test_rerun_attempts.py::test_attempt_timeline_target_and_properties",
    "tests/replays/test_rerun_save.py::test_ctrl_c_finishes_the_file_with_what_was_converted",
    "tests/replays/test_rerun_save.py::test_footer_by_default_and_no_footer",
    "tests/replays/test_rerun_save.py::test_mask_modes",
    "tests/replays/test_rerun_save.py::test_save_rrd_contents",
    "tests/replays/test_rerun_save.py::test_web_fixed_ports_and_sigterm_stops_the_server",
    "tests/replays/test_split_logs.py::test_every_part_passes_check",
    "tests/rig/test_jog.py::test_interactive_and_direction_check",
    "tests/rig/test_selftest.py::test_healthy_finger_passes_and_is_logged",
    "tests/rig/test_selftest.py::test_sensor_that_sticks_after_the_start_fails",
    "tests/rig/test_selftest.py::test_stalled_motor_fails_exit_1",
    "tests/rig/test_selftest.py::test_stuck_sensor_fails",
    "tests/runtime/test_device_stop.py::test_logs_record_the_resolved_stop_and_replay",
    "tests/runtime/test_faults.py::test_fault_path",
    "tests/runtime/test_faults.py::test_slip_retries_same_target_then_moves_on",
    "tests/runtime/test_hostile_device.py::test_estop_is_written_first_and_within_5_ms_of_the_fault",
    "tests/runtime/test_live_emulator.py::test_full_pluck_over_pty",
    "tests/runtime/test_live_emulator.py::test_one_percent_corruption_still_completes",
    "tests/runtime/test_live_emulator.py::test_stuck_sensor_over_emulator_ends_in_its_fault",
    "tests/runtime/test_live_protocols.py::test_live_pluck_with_either_protocol",
    "tests/runtime/test_log_safety.py::test_a_second_run_on_one_log_path_is_refused_and_the_first_log_kept",
    "tests/runtime/test_sim_run.py::test_altered_force_sample_diverges",
    "tests/runtime/test_sim_run.py::test_every_documented_channel_has_messages",
    "tests/runtime/test_sim_run.py::test_log_times_are_the_runs_wall_clock_start_plus_the_core_clock",
    "tests/runtime/test_sim_run.py::test_same_seed_same_payloads",
    "tests/runtime/test_sim_run.py::test_split_log_parts_are_complete_and_continuous",
    "tests/runtime/test_tile_scenes.py::test_run_sim_on_tiles_with_the_paper_rule_logs_real_frames",
    "tests/runtime/test_tile_scenes.py::test_sim_on_tiles_plucks_and_the_shoots_leave_the_frame",
    "tests/runtime/test_vision_worker.py::test_live_frames_keep_their_rate_while_a_slow_model_runs",
    "tests/runtime/test_vision_worker.py::test_sim_run_with_vision_latency_is_deterministic_and_replays",
    "tests/vocab/test_schemas.py::test_every_golden_message_fits_its_channels_schema",
    "tests/vocab/test_schemas.py::test_logs_recorded_now_fit_and_carry_these_schemas",
    "tests/vocab/test_schemas.py::test_the_fast_check_agrees_with_jsonschema",
    "tests/study/test_study.py::test_cli_compare_and_trial",
    "tests/study/test_study.py::test_files_reproducible",
    "tests/study/test_study.py::test_preset_stroke_breaks_or_slips_more_stems_when_diameters_vary",
    "tests/study/test_study.py::test_preset_stroke_is_fine_for_the_diameter_it_was_set_for",
    "tests/study/test_study.py::test_small_study_reproducible_bit_for_bit",
    "tests/test_api_doc.py::test_api_doc_snippets_run",
    "tests/test_cli.py::test_port_fails_clearly_without_traceback",
    "tests/test_signals.py::test_quiet_still_says_why_a_run_failed",
    "tests/test_signals.py::test_sigint_during_a_live_start_up_exits_130_without_a_traceback",
    "tests/test_signals.py::test_sigkill_loses_at_most_the_last_flush",
    "tests/test_signals.py::test_signal_in_the_first_instant_is_honoured",
    "tests/test_signals.py::test_signal_stops_safely_and_finishes_log",
    "tests/vision/test_learned.py::test_shipped_model_on_dev_tiles_one_per_camera",
    "tests/vision/test_model.py::test_colour_region_fit_save_load_detect",
    "tests/vision/test_model.py::test_compiled_tree_descent_equals_numpy",
    "tests/vision/test_model.py::test_tree_ensemble_equals_sklearn",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.split("[", 1)[0] in SLOW_TESTS:
            item.add_marker(pytest.mark.slow)
