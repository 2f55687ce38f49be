"""Train the ANFIS planner: ``python train.py`` (Hydra; see configs/ and the README)."""

import hydra
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> float:
    from anfis_torch.training import run

    report = run(cfg)
    print(f"run: {cfg.run_dir}")
    print(f"IK mean MSE {report['ik']['mean_mse_rad2']:.3g} rad^2, PP mean MSE "
          f"{report['pp']['mean_mse_mm2']:.3g} mm^2, training {report['train_seconds']:.1f} s")
    for axis, pair in report["closed_loop"].items():
        a = pair["anfis"]
        print(f"closed loop {axis}: commanded {a['commanded_deg']:.1f} deg, achieved {a['achieved_deg']:.2f}, "
              f"max error {a['rotation_error_deg']:.3f} deg, distortion {a['grasp_distortion_mm']:.3f} mm")
    for axis, pair in report.get("physics", {}).items():
        if axis not in ("X", "Y", "Z"):
            continue
        cells = [f"{name} {m['commanded_deg']:.1f} -> {m['object_deg']:.1f} deg (dropped {m['dropped']}/{m['grasps']})"
                 for name, m in pair.items()]
        print(f"physics {axis} ({report['physics']['object']}): " + ", ".join(cells))
    return float(report["ik"]["mean_mse_rad2"])  # the sweep objective


if __name__ == "__main__":
    main()
