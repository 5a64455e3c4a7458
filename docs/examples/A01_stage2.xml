<?xml version="1.0" encoding="UTF-8" ?>
<!-- LaPre et al. (2017) amputee workflow, subject A01, STAGE 2 (AutoPlaceA01_v2.m, second
     coarseMarkerSearch call): the four thigh-cluster markers of the amputated (left) side
     together with the socket joint frame in the prosthesis body, with a 4-DOF socket
     (socket_tx, socket_tz locked) and the socket penalties (optZerosFlag = true).
     Run after stage 1 (its output is this stage's input):
         python -m osimlite.refine docs/examples/A01_stage1.xml docs/examples/A01_stage2.xml
     Alone, it refines <model_file> (here the authors' own stage-1 result).
     Weights and steps are the authors' as-run values (manifest: as_run_by_the_authors):
     socket-flexion weight 20 (HEAD ObjFun.m: 30), JOINT_ORIENT step 0.01 rad (HEAD: 0.005). -->
<OpenSimDocument Version="40000">
	<MarkerRefinementTool name="A01_stage2_prosthesis_thigh_and_socket">
		<model_from_previous_stage>true</model_from_previous_stage>
		<model_file>../shared/data/lapre2017/A01/models/A01_passive_ROBPROS_auto_marker_place_6dof_base_locked_z.osim</model_file>
		<trials>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0015_IK_Settings.xml</ik_setup_file>
		</trials>
		<validation_trials>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0017_IK_Settings.xml</ik_setup_file>
			<ik_setup_file>../shared/data/lapre2017/A01/ik_setup/A01_PREF_T0018_IK_Settings.xml</ik_setup_file>
		</validation_trials>
		<!-- markerNames = prosThighMarkerNames -->
		<markers>L_THIGH_PROX_POST L_THIGH_PROX_ANT L_THIGH_DIST_POST L_THIGH_DIST_ANT</markers>
		<!-- jointNames = {'socket'}: the socket joint frame in the prosthesis body pylon_socket (the
		     OpenSim 3.x owner body: the joint's <location>/<orientation>; the 3.x joint is reversed,
		     so naming the body is clearer than parent/child):
		     socket_JOINT_CENTER x|y|z = tx ty tz (m), socket_JOINT_ORIENT x|y|z = rx ry rz (rad),
		     searched after the markers -->
		<joints>
			<JointPlacement name="socket"><frame>pylon_socket</frame></JointPlacement>
		</joints>
		<!-- fixedMarkerCoords (the toolbox's names are accepted as they are) -->
		<locked_marker_coordinates>
			<lock>socket_JOINT_CENTER z</lock> <lock>socket_JOINT_ORIENT x</lock> <lock>socket_JOINT_ORIENT y</lock>
		</locked_marker_coordinates>
		<coordinate_locks>
			<CoordinateLock name="mtp_angle_r">false</CoordinateLock>
			<CoordinateLock name="foot_flex">false</CoordinateLock>
			<CoordinateLock name="knee_angle_l">false</CoordinateLock>
			<CoordinateLock name="socket_tx">true</CoordinateLock>
			<CoordinateLock name="socket_ty">false</CoordinateLock>
			<CoordinateLock name="socket_tz">true</CoordinateLock>
			<CoordinateLock name="socket_flexion">false</CoordinateLock>
			<CoordinateLock name="socket_adduction">false</CoordinateLock>
			<CoordinateLock name="socket_rotation">false</CoordinateLock>
		</coordinate_locks>
		<objective>toolbox</objective>
		<tilt_weight>10</tilt_weight>
		<tilt_coordinate>pelvis_tilt</tilt_coordinate>
		<!-- optZerosFlag = true: SOCKETcost = 20 socket_flexion(row flexionZero = 40, frame 39)^2 [deg^2]
		     + 10 (socket_ty at the first frame, mm)^2 -->
		<optimize_zeros>true</optimize_zeros>
		<zero_penalties>
			<CoordinatePenalty name="socket_flexion"><weight>20</weight><frames>39</frames><target>0</target></CoordinatePenalty>
			<CoordinatePenalty name="socket_ty"><weight>10</weight><frames>0</frames><target>0</target></CoordinatePenalty>
		</zero_penalties>
		<method>gradient</method>
		<step_size>0.001</step_size>
		<angle_step_size>0.01</angle_step_size>
		<convergence_threshold>1</convergence_threshold>
		<max_marker_displacement>0.1</max_marker_displacement>
		<output_model_file>A01_stage2_refined.osim</output_model_file>
		<report_file>A01_stage2_refine_report.json</report_file>
		<log_file>A01_stage2_refine.log</log_file>
	</MarkerRefinementTool>
</OpenSimDocument>
