"""``clpfpso devices``: list OpenCL platforms and devices, and self-test each one."""
from __future__ import annotations

import time


def add_arguments(p) -> None:
    p.add_argument("--no-test", action="store_true", help="only list, do not build/run the self-test kernel")


def run(args) -> int:
    from clpfpso.device import HOW_TO_GET_A_DEVICE, Device, list_devices
    infos = list_devices()
    if not infos:
        print("no OpenCL platforms found.\n" + HOW_TO_GET_A_DEVICE)
        return 1
    n_ok = 0
    last_platform = None
    for info in infos:
        if info.platform_index != last_platform:
            print(f"platform {info.platform_index}: {info.platform_name} ({info.platform_version})")
            last_platform = info.platform_index
        print(f"  device {info.spec}: {info.name}  type={info.type} compute_units={info.compute_units} "
              f"max_work_group={info.max_work_group_size} local_mem={info.local_mem_size // 1024} KiB "
              f"global_mem={info.global_mem_size // 2**20} MiB driver={info.driver_version}")
        if args.no_test:
            continue
        t0 = time.perf_counter()
        try:
            dev = Device(info)
            ok, msg = False, ""
            # run the self-test repeatedly for about a second, so flaky devices show up
            while True:
                ok, msg = dev.self_test()
                if not ok or time.perf_counter() - t0 > 1.0:
                    break
        except Exception as e:
            ok, msg = False, (str(e).strip().splitlines() or [type(e).__name__])[0]
        n_ok += ok
        print(f"    self-test: {'PASS' if ok else 'FAIL'} ({msg}, {time.perf_counter() - t0:.2f} s)")
    if not args.no_test and n_ok == 0:
        print(HOW_TO_GET_A_DEVICE)
        return 1
    return 0
