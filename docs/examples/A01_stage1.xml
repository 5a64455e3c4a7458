<?xml version="1.0" encoding="UTF-8" ?>
<!-- LaPre et al. (2017) amputee workflow, subject A01, STAGE 1 (AutoPlaceA01_v2.m, first
     coarseMarkerSearch call): the markers of the whole body and of the prosthesis, with a free
     6-DOF socket. Run from the repository root:
         python -m osimlite.refine docs/examples/A01_stage1.xml docs/examples/A01_stage2.xml
     (the data paths are relative to the repository root: ../shared/data beside it).
     Settings transcribed from ../shared/data/lapre2017/A01/manifest.json (refinement.stages[0]);
     docs/refine.md "Stages" says how to write these files for another subject. -->
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="A01_stage1_rest_of_body_and_prosthesis">
		<model_file>../shared/data/lapre2017/A01/models/A01_Left_TTAmp_SR1_scaled.osim</model_file>
		<!-- the refinement trial (the wrapper's generic IK setup: weights, time range 0..1.2 s) -->
		<trials>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0015_IK_Settings.xml</ik_setup_file>
		</trials>
		<!-- the other strides: validation trials (not fitted; they choose the prior's λ and stop the search) -->
		<validation_trials>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0017_IK_Settings.xml</ik_setup_file>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0018_IK_Settings.xml</ik_setup_file>
		</validation_trials>
		<!-- markerNames = robProsMarkerNames, in the toolbox's search order -->
		<markers>
			R_AC L_AC R_ASIS L_ASIS R_PSIS L_PSIS
			R_THIGH_PROX_POST R_THIGH_PROX_ANT R_THIGH_DIST_POST R_THIGH_DIST_ANT
			R_SHANK_PROX_ANT R_SHANK_PROX_POST R_SHANK_DIST_POST R_SHANK_DIST_ANT
			R_HEEL_SUP R_HEEL_MED R_HEEL_LAT R_TOE R_1ST_MET R_5TH_MET
			L_SHANK_PROX_POST L_SHANK_PROX_ANT L_SHANK_DIST_ANT L_SHANK_DIST_POST
			L_HEEL_SUP L_HEEL_MED L_HEEL_LAT L_TOE L_1ST_MET L_5TH_MET
		</markers>
		<!-- fixedMarkerCoords -->
		<locked_marker_coordinates>
			<lock>L_HEEL_SUP y</lock> <lock>L_TOE x</lock> <lock>L_TOE y</lock> <lock>L_TOE z</lock>
		</locked_marker_coordinates>
		<!-- markerPlacer.m: mtp_angle_r, foot_flex (no mtp_angle_l on the prosthesis side) and
		     knee_angle_l always unlocked; coordLockNames/coordLockStates: all six socket
		     coordinates free (6-DOF socket). Used by the IK during the search only. -->
		<coordinate_locks>
			<CoordinateLock name="mtp_angle_r">false</CoordinateLock>
			<CoordinateLock name="foot_flex">false</CoordinateLock>
			<CoordinateLock name="knee_angle_l">false</CoordinateLock>
			<CoordinateLock name="socket_tx">false</CoordinateLock>
			<CoordinateLock name="socket_ty">false</CoordinateLock>
			<CoordinateLock name="socket_tz">false</CoordinateLock>
			<CoordinateLock name="socket_flexion">false</CoordinateLock>
			<CoordinateLock name="socket_adduction">false</CoordinateLock>
			<CoordinateLock name="socket_rotation">false</CoordinateLock>
		</coordinate_locks>
		<!-- ObjFun.m: sum over IK frames 3..N-3 of (1000 TSE)^2 + 10 mean(pelvis_tilt deg^2) -->
		<objective>toolbox</objective>
		<tilt_weight>10</tilt_weight>
		<tilt_coordinate>pelvis_tilt</tilt_coordinate>
		<!-- optZerosFlag = false in stage 1: the socket penalties are listed but not applied
		     (flexionZero = 40 is the 1-based row of the IK output: frame index 39) -->
		<optimize_zeros>false</optimize_zeros>
		<zero_penalties>
			<CoordinatePenalty name="socket_flexion"><weight>20</weight><frames>39</frames><target>0</target></CoordinatePenalty>
			<CoordinatePenalty name="socket_ty"><weight>10</weight><frames>0</frames><target>0</target></CoordinatePenalty>
		</zero_penalties>
		<method>gradient</method>
		<!-- pattern search (method pattern): 1 mm steps, convThresh 1 = a pass where nothing moved -->
		<step_size>0.001</step_size>
		<angle_step_size>0.005</angle_step_size>
		<convergence_threshold>1</convergence_threshold>
		<max_marker_displacement>0.1</max_marker_displacement>
		<output_model_file>A01_stage1_refined.osim</output_model_file>
		<report_file>A01_stage1_refine_report.json</report_file>
		<log_file>A01_stage1_refine.log</log_file>
	</MarkerRefinementTool>
</OpenSimDocument>
