"""Export a checkpoint's networks for deployment and check them against PyTorch.

ONNX (default, opset 17): OUT.onnx is DepthNet (input 'image' (B, 3, H, W) float32 RGB in [0, 1] at
the checkpoint's resolution, output 'depth' (B, 1, H, W)); OUT.pose.onnx is PoseNet (inputs
'img_tgt', 'img_ref', output 'pose' (B, 6) = (t, axis-angle) of T_ref_tgt). The batch axis is
dynamic. --format torchscript writes OUT.pt / OUT.pose.pt instead (files are named by format,
whatever suffix OUT has). Existing files are refused unless --overwrite. After writing, the files
are run (onnxruntime / torch.jit) on a random batch and compared with PyTorch; a mismatch is an
error and leaves no file. Needs the optional extras for ONNX: pip install 'scvo[export]'.

Examples:
  scvo export runs/tum/last.ckpt deploy/scvo.onnx
  scvo export runs/tum/last.ckpt deploy/scvo --format torchscript     (deploy/scvo.pt, deploy/scvo.pose.pt)
"""

from __future__ import annotations

import argparse

NAME = "export"
HELP = "export DepthNet/PoseNet to ONNX (or TorchScript), verified against PyTorch"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", metavar="CKPT", help="checkpoint written by 'scvo train'")
    parser.add_argument("out", metavar="OUT.onnx", help="DepthNet file; PoseNet goes next to it as OUT.pose.onnx")
    parser.add_argument("--format", choices=("onnx", "torchscript", "ckpt"), default="onnx",
                        help="default onnx; ckpt: a compact scvo inference checkpoint OUT (weights only, no optimiser)")
    parser.add_argument("--weights", choices=("float16", "int8"), default="float16",
                        help="--format ckpt: weight storage (int8: per-channel scales, a quarter of float32)")
    parser.add_argument("--no-verify", action="store_true", help="skip the parity check against PyTorch")
    parser.add_argument("--overwrite", action="store_true", help="replace existing OUT / OUT.pose files")


def run(args: argparse.Namespace) -> int:
    from scvo.cli._common import check_output_file, require_checkpoint_path

    require_checkpoint_path(args.checkpoint)  # before torch is imported
    check_output_file(args.out, "OUT")
    from depth.export import export_models, output_paths

    if args.format == "ckpt":
        return _export_ckpt(args)
    # refuse existing files before the checkpoint is loaded
    for path in output_paths(args.out, args.format):
        if path.exists() and not args.overwrite and not path.is_dir():
            from scvo.cli import CliError

            raise CliError(f"{path}: exists; pass --overwrite to replace it")

    result = export_models(args.checkpoint, args.out, format=args.format, verify=not args.no_verify,
                           overwrite=args.overwrite)
    print(f"depth: {result.depth_path}")
    if result.pose_path is not None:
        print(f"pose:  {result.pose_path}")
    if result.max_abs_diff:
        diffs = ", ".join(f"{k} {v:.2g}" for k, v in result.max_abs_diff.items())
        print(f"verified against PyTorch (max |diff|: {diffs})")
    return 0


def _export_ckpt(args: argparse.Namespace) -> int:
    """--format ckpt (added by H6 for issue 10): the inference checkpoint of CKPT, loadable everywhere a checkpoint is."""
    from pathlib import Path

    from depth.checkpoint import export_inference_checkpoint

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        from scvo.cli import CliError

        raise CliError(f"{out}: exists; pass --overwrite to replace it")
    export_inference_checkpoint(args.checkpoint, out, encoding=args.weights)
    print(f"inference checkpoint ({args.weights} weights): {out} ({out.stat().st_size / 2**20:.1f} MiB)")
    return 0
