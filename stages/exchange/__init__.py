"""Exchange with the field's tools: scans out to other detectors, their detections back in, results out.

    forecasts / dataset artifact --scans.export_scans--> OUT/velodyne/NNNNNN.bin + OUT/manifest.json
    external detector's labels + that manifest --imported.run_import_detections--> detections artifact
    detections / track artifact --nuscenes--> nuScenes detection / tracking submission JSON

The KITTI text formats (labels, calib) are read and written by the flows layer (flows/kitti_exchange.py),
which joins the KITTI code of the track stage with these functions.
"""
